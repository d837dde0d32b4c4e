"""torchrl-fpo: Fingerprint Policy Optimisation and its baselines as TorchRL components."""

from torchrl_fpo.transforms import SampleEnvVariable
from torchrl_fpo.variables import BetaVariable, DiscreteVariable, EnvVariable

__version__ = "0.1.0"
__all__ = ["BetaVariable", "DiscreteVariable", "EnvVariable", "SampleEnvVariable", "__version__"]
