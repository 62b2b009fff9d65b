"""Scenarios as plain PettingZoo environments (no RLlib import) and their STL specs (``envs/specs``).

Layering: ``stlmarl`` <- ``envs`` <- ``callbacks`` <- ``jobs``.
"""
