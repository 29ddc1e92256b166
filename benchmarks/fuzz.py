"""Long fuzzing campaigns over ccjax's public entry points (the suite's `tests/test_fuzz.py` runs a short one).

    python benchmarks/fuzz.py --cases 20000 --seed 13          # host cases and device cases, figures at the end
    python benchmarks/fuzz.py --seed 13 --case 4711 --verbose  # replay one case

Cases and their oracle are in `tests/fuzzing.py`: each case returns a valid result or raises a documented ccjax
error; anything else (another exception, a wrong or non-finite result, a numpy warning, a case past its time
limit) is an escape. Case `i` of seed `s` is reproducible on its own.
"""

import argparse
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]  # this checkout's ccjax and the cases beside its tests

import fuzzing  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=13)
    parser.add_argument("--case", type=int, default=None, help="replay this case index alone")
    parser.add_argument("--host-only", action="store_true", help="skip the device (JAX) cases")
    parser.add_argument("--device-share", type=float, default=0.02, help="fraction of device (JAX) cases")
    parser.add_argument("--time-limit", type=float, default=120.0, help="seconds per case before it counts as a hang")
    parser.add_argument("--verbose", action="store_true")
    args = parser.parse_args(argv)

    cases, weights = fuzzing.campaign(device=not args.host_only, device_share=args.device_share)
    start = time.perf_counter()
    report = fuzzing.run_cases(cases, args.cases, args.seed, weights=weights, time_limit=args.time_limit,
                               errors=fuzzing.accepted_errors(), only=args.case)
    if args.verbose:
        for outcome in report.outcomes:
            print(f"{outcome.index} {outcome.name}: {outcome.kind} ({outcome.seconds:.3f} s) {outcome.detail}")
    print(report.summary())
    print(f"\n{'case':<20} {'valid':>7} {'errors':>7} {'known':>7} {'escapes':>7}")
    for name, (ok, error, known, escape) in report.counts().items():
        print(f"{name:<20} {ok:>7} {error:>7} {known:>7} {escape:>7}")
    print(f"\n{platform.machine()}, python {platform.python_version()}; wall {time.perf_counter() - start:.1f} s")
    return 1 if report.escapes else 0


if __name__ == "__main__":
    sys.exit(main())
