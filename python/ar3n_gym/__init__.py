"""The AR3n environment for Gymnasium, from the Rust core the AR3n daemons run.

    import gymnasium as gym
    import ar3n_gym
    env = gym.make("AR3n-v0", action="squashed")      # or ar3n_gym.AR3nEnv(...)
    obs, info = env.reset(seed=1, options={"shape": "circle"})

The observation is the last 25 tracking errors (cm, newest first) sampled at 50 Hz; the action
sets the assistance gain kappa of the proportional controller for the next 20 ms of 1 kHz
physics. ``action="kappa"`` takes kappa in [0, 1]; ``action="squashed"`` takes a in [-1, 1]
(what SB3's SAC emits) with kappa = (a + 1) / 2 — the convention of an SB3 policy exported with
``ar3n.output = squashed-action`` (docs/policies.md).
"""

from ._ar3n import __version__, default_config_toml, shape_sets
from .env import AR3nEnv
from .vector import AR3nVecEnv
from .work import Stopped, between, check, cohort, evaluate, train

__all__ = ["AR3nEnv", "AR3nVecEnv", "Stopped", "between", "check", "cohort", "default_config_toml",
           "evaluate", "shape_sets", "train", "__version__"]

import gymnasium as _gym

if "AR3n-v0" not in _gym.registry:
    _gym.register(id="AR3n-v0", entry_point="ar3n_gym.env:AR3nEnv")
