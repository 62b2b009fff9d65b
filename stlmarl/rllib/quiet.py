"""Silence, at its source, the one RLlib message that says nothing to a user of ours."""

import logging


class _RLlibsOwnDeprecation(logging.Filter):
    """RLlib 2.61 builds a deprecated ``RLModuleConfig`` inside ``RLModule.__init__`` itself
    (``rl_module.py``, "keep it here for now") and warns about it in every process that builds a
    module: a deprecation of RLlib's own code that no caller can avoid. Only that message is
    dropped; every other deprecation warning stays."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "RLModule(config=[RLModuleConfig object])" not in record.getMessage()


logging.getLogger("ray._common.deprecation").addFilter(_RLlibsOwnDeprecation())
