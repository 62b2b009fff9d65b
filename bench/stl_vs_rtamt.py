"""Our STL engine against rtamt on the paper's formulas, measured side by side in one process.

How to run:  .venv/bin/python -m bench.stl_vs_rtamt [--quick]

For every formula of the spec files (envs/specs/*.yaml), traces of 25 / 150 / 1000 steps and
batches of 1 / 64 / 1024 traces, it prints our time for the robustness signal of the whole batch
(``Formula.robustness_signal``, validation included), rtamt's discrete-time offline monitor looped
over the batch, and the ratio. The two are timed interleaved, best of several rounds. rtamt is
given its best case: each specification is parsed once and only ``evaluate`` is timed, and at big
batches it is timed on a sample of traces and scaled to the batch (its loop is linear in the
batch by construction; the sample size is printed). Results are checked equal before timing.

Then the per-step reward: ``robustness(t=0)`` of each formula on 48 windows of 25 steps (6 agents
x 8 envs) and the scenario's whole reward (``stlmarl.stl.reward.window_reward``). Targets: >= 200x rtamt at batch 1024 x
150 steps for every formula; under 50 us per formula for the per-step reward.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from envs.specs import SPEC_DIR
from stlmarl.stl import load_spec
from stlmarl.stl.export import to_rtamt
from stlmarl.stl.reward import window_reward, window_trace


def best_time(fn, rounds: int, min_seconds: float = 0.05) -> float:
    """Best per-call time over ``rounds`` rounds, each long enough to be measured."""
    calls, best = 1, float("inf")
    while True:  # calibrate the number of calls per round
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds or calls >= 2**16:
            break
        calls *= 4
    best = elapsed / calls
    for _ in range(rounds - 1):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def rtamt_monitor(formula):
    import rtamt

    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in sorted(formula.signals):
        spec.declare_var(name, "float")
    spec.spec = to_rtamt(formula)
    spec.parse()
    return spec


def signals_for(formula, batch: int, steps: int, rng) -> dict[str, np.ndarray]:
    return {name: rng.uniform(-5.0, 30.0, size=(batch, steps)) for name in sorted(formula.signals)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds and a smaller rtamt sample")
    args = parser.parse_args()
    rounds = 2 if args.quick else 5
    sample_cap = 4 if args.quick else 16
    rng = np.random.default_rng(0)
    specs = [load_spec(p) for p in sorted(SPEC_DIR.glob("*.yaml"))]

    print("Robustness signal of a whole batch: ours vs rtamt (rtamt looped over the batch)")
    header = f"{'formula':42s} {'steps':>5s} {'batch':>5s} {'ours':>10s} {'rtamt':>10s} {'ratio':>9s}  rtamt sample"
    print(header)
    print("-" * len(header))
    worst_target = float("inf")
    for spec in specs:
        for entry in spec.formulas:
            formula = entry.formula
            monitor = rtamt_monitor(formula)
            for steps in (25, 150, 1000):
                for batch in (1, 64, 1024):
                    signals = signals_for(formula, batch, steps, rng)
                    sample = min(batch, sample_cap if steps < 1000 else max(1, sample_cap // 4))
                    datasets = [
                        {"time": list(range(steps)), **{n: signals[n][b].tolist() for n in signals}}
                        for b in range(sample)
                    ]
                    ours_result = formula.robustness_signal(signals)
                    theirs = np.array([v for _, v in monitor.evaluate(datasets[0])])
                    np.testing.assert_allclose(ours_result[0], theirs, rtol=0, atol=1e-7)

                    ours = theirs_t = float("inf")
                    for _ in range(rounds):  # interleaved
                        ours = min(ours, best_time(lambda f=formula, x=signals: f.robustness_signal(x), 1))
                        start = time.perf_counter()
                        for d in datasets:
                            monitor.evaluate(d)
                        theirs_t = min(theirs_t, (time.perf_counter() - start) / sample * batch)
                    ratio = theirs_t / ours
                    if steps == 150 and batch == 1024:
                        worst_target = min(worst_target, ratio)
                    name = f"{spec.name}/{entry.name}"
                    print(
                        f"{name:42s} {steps:5d} {batch:5d} {ours * 1e3:8.3f}ms {theirs_t * 1e3:8.1f}ms "
                        f"{ratio:8.0f}x  {sample}/{batch}"
                    )
    print(f"\nworst ratio at batch 1024 x 150 steps: {worst_target:.0f}x (target >= 200x)")

    print("\nPer-step reward: 48 windows (6 agents x 8 envs) of 25 steps")
    header = f"{'formula':42s} {'robustness(t=0)':>16s}"
    print(header)
    print("-" * len(header))
    worst = 0.0
    for spec in specs:
        signals = {n: rng.uniform(0.0, 30.0, size=(48, spec.window)) for n in spec.signal_names}
        trace = window_trace(spec, signals)
        for entry in spec.formulas:
            t = best_time(lambda f=entry.formula, x=signals: f.robustness(x, 0), rounds)
            worst = max(worst, t)
            print(f"{spec.name + '/' + entry.name:42s} {t * 1e6:13.1f} us")
        whole = best_time(lambda sp=spec, x=signals: window_reward(sp, x), rounds)
        shared = best_time(lambda sp=spec, x=trace: window_reward(sp, x), rounds)
        print(
            f"{spec.name + ' reward (all formulas)':42s} {whole * 1e6:13.1f} us"
            f"   ({shared * 1e6:.1f} us on an already validated trace)"
        )
    print(f"\nslowest formula per step: {worst * 1e6:.1f} us (target < 50 us)")


if __name__ == "__main__":
    main()
