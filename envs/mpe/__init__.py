"""The paper's MPE tasks, Simple Coordination II and Simple Spread II, as mpe2 scenarios.

>>> from envs.mpe import simple_coordination2, simple_spread2
>>> env = simple_coordination2.parallel_env(N=3)             # PettingZoo ParallelEnv
>>> safe = simple_spread2.parallel_env(N=4, shield=True)     # observations with an action_mask

Each module follows mpe2's layout (``raw_env``, ``env``, ``parallel_env``, ``Scenario``; its
docstring is the doc table). What both share: the scenario :mod:`.core` and the raw env :mod:`.raw`;
their parallel envs (the backend, the shield): :mod:`.parallel`; the compiled step :mod:`.compiled`
and a runner's envs stepped as one batch :mod:`.batched`; the particle shield's model and its
backups' barriers: :mod:`.model`.
"""

from . import simple_coordination2, simple_spread2
from .model import MPEModel, Snapshot

__all__ = ["MPEModel", "Snapshot", "simple_coordination2", "simple_spread2"]
