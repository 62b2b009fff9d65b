"""RLlib callbacks: the STL reward (rewritten into the episodes, so GAE sees it), the episodes'
safety and STL metrics (:mod:`callbacks.stl`).

Layering: ``stlmarl`` <- ``envs`` <- ``callbacks`` <- ``jobs``; RLlib is imported only here and in
``stlmarl.rllib``.
"""
