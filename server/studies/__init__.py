"""Offline studies of the controller: the theory bounds beside a run, the model constants, sweeps over h, the paper reproduction."""
