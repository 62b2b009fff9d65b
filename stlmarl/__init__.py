"""stlmarl: the core library of the STL-guided MARL platform.

``stlmarl.stl`` is the STL language, its robustness semantics and the scenario specs; the safety
shield (``stlmarl.shield``), the RLlib pieces (``stlmarl.rllib``) and MLflow tracking
(``stlmarl.tracking``) come with their issues. ``stlmarl`` imports nothing from ``envs``,
``callbacks`` or ``jobs``.
"""

__version__ = "0.1.0"
