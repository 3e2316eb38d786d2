"""The PETC controller core: numpy and the standard library only.

Implements the paper's periodic event-triggered adaptive barrier law
(eq:petc_TBG, eq:petc_transformed_error, eq:petc_filter,
eq:petc_control_policy, eq:petc_saturation_function, eq:petc_mechanism) as
small pure modules composed by :func:`step`. Nothing here imports MuJoCo,
pinocchio, viser, FastAPI, rerun or pydantic; a test checks that.
"""

from .core import Observation as Observation
from .core import Output as Output
from .core import PetcState as PetcState
from .core import initial_state as initial_state
from .core import step as step
from .params import TRIGGER_MODES as TRIGGER_MODES
from .params import LawParams as LawParams
from .params import Limits as Limits
from .params import ParamError as ParamError
from .params import PetcParams as PetcParams
from .params import Range as Range
from .params import TriggerParams as TriggerParams
from .tbg import tbg as tbg
