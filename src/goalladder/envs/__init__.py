"""The tasks: continuous CartPole, MountainCarContinuous and five Metaworld v3 tasks.

`make_env(name)` builds one; `ENV_SPECS` lists them with the paper's instructions;
`expert_policy(env)` gives a scripted policy that solves it.
"""

from goalladder.envs.experts import expert_policy
from goalladder.envs.registry import ENV_SPECS, EnvSpec, UnknownEnvError, get_spec, make_env
from goalladder.envs.wrappers import Measurement

__all__ = [
    "ENV_SPECS",
    "EnvSpec",
    "Measurement",
    "UnknownEnvError",
    "expert_policy",
    "get_spec",
    "make_env",
]
