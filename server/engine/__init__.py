"""The simulation engine: the MuJoCo plant, its models, the compiled loop, references, one run, its record."""
