"""Silence, at their source, the few Ray messages that say nothing to a user of ours.

Each filter drops one exact message at the logger that emits it; every other record of those
loggers (deprecations, warnings, errors) stays. Imported first by :mod:`stlmarl.rllib`, so it is in
place in the driver and in every Ray worker that unpickles our callbacks, connector or modules.
"""

import logging


class _DropMessage(logging.Filter):
    """Drops the records whose message contains ``text``."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text

    def filter(self, record: logging.LogRecord) -> bool:
        return self.text not in record.getMessage()


#: logger -> the one message dropped there, and why
DROPPED = {
    # RLlib 2.61 builds a deprecated RLModuleConfig inside RLModule.__init__ itself (rl_module.py,
    # "keep it here for now") and warns about it in every process that builds a module: a
    # deprecation of RLlib's own code that no caller can avoid.
    "ray._common.deprecation": "RLModule(config=[RLModuleConfig object])",
    # "You are running PPO on the new API stack! This is the new default behavior...": the
    # platform chose that stack on purpose (stlmarl.rllib.algorithms); nothing to act on.
    "ray.rllib.algorithms.algorithm_config": "on the new API stack! This is the new default behavior",
    # Tune's system monitor asks for a GPU package on every algorithm build; training on the CPU
    # (and the GPU's own utilisation) does not depend on it.
    "ray.tune.utils.util": "Install gputil for GPU system monitoring.",
}

for _logger, _text in DROPPED.items():
    logging.getLogger(_logger).addFilter(_DropMessage(_text))
