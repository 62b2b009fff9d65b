"""RLlib callbacks (STL reward, safety and STL metrics, MLflow logging): the training issue.

Layering: ``stlmarl`` <- ``envs`` <- ``callbacks`` <- ``jobs``; RLlib is imported only here and in
``stlmarl.rllib``.
"""
