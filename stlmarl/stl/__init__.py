"""Signal Temporal Logic: a text language, its robustness semantics and scenario specs.

>>> from stlmarl.stl import parse
>>> phi = parse("always[0, 2] (gap - margin >= 0)", {"margin": 1.0})
>>> sorted(phi.signals)
['gap']
>>> float(phi.robustness({"gap": [3.0, 2.5, 4.0, 0.0]}))
1.5

Syntax (precedence from loosest): ``->``/``implies`` < ``or``/``|`` < ``and``/``&`` <
``until[a,b]``/``U[a,b]`` < prefix ``not``/``!``, ``always[a,b]``/``G[a,b]``,
``eventually[a,b]``/``F[a,b]`` < comparisons ``>= > <= <`` of arithmetic expressions (``+ - * /
**``, unary minus, ``abs() sqrt() min() max()``, numbers such as ``1e-3``, signal and constant
names). Binary logical operators associate to the right. Intervals are integer steps; a bound may
be a named constant; ``[a, inf]`` or no interval at all runs to the end of the trace.
Semantics and the partial-trace convention: :mod:`stlmarl.stl.semantics`; spec files:
:mod:`stlmarl.stl.spec`; the reward a spec pays: :mod:`stlmarl.stl.reward`.
"""

from .errors import STLError, STLSyntaxError
from .formula import Formula, parse
from .reward import DifferenceCredit, SignalWindow, score_windows
from .semantics import Trace, prepare_trace
from .spec import Spec, SpecFormula, load_spec

__all__ = [
    "DifferenceCredit",
    "Formula",
    "STLError",
    "STLSyntaxError",
    "SignalWindow",
    "Spec",
    "SpecFormula",
    "Trace",
    "load_spec",
    "parse",
    "prepare_trace",
    "score_windows",
]
