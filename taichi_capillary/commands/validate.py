"""``capillary validate TARGET``: run a component's analytic checks and print the errors.

Targets are listed in ``TARGETS`` (name -> (help, "module:function")); the function takes the
parsed arguments and returns a list of results with ``name``, ``error``, ``bound``, ``metric``
and ``passed``. Adding a target (e.g. ``particles``) is one entry here and one function in its
own module.
"""

from __future__ import annotations

import argparse
import importlib
import time

from taichi_capillary.commands._common import add_arch_argument, add_group, formatter

TARGETS: dict[str, tuple[str, str]] = {
    "lbm": ("lattice-Boltzmann solver: Poiseuille (f64, f32), Brinkman, row-flux conservation",
            "taichi_capillary.commands.validate:validate_lbm"),
}


def register(subparsers) -> None:
    _, group = add_group(subparsers, "validate", "run analytic validation cases")
    for name, (help_text, _) in TARGETS.items():
        parser = group.add_parser(name, help=help_text, description=help_text,
                                  formatter_class=formatter())
        parser.add_argument("--quick", action="store_true", help="fewer cases")
        parser.add_argument("--threads", type=int, default=None, help="CPU threads for Taichi")
        add_arch_argument(parser)
        if name == "lbm":
            parser.add_argument("--no-network", action="store_true",
                                help="skip the row-flux check on the default bed (slowest case)")
        parser.set_defaults(func=run, target=name)


def validate_lbm(args: argparse.Namespace) -> list:
    from taichi_capillary import lbm_validation
    from taichi_capillary.flow import ensure_taichi

    ensure_taichi(args.arch, threads=args.threads)
    cases = lbm_validation.channel_cases(quick=args.quick)
    if not args.no_network:
        def network():
            from taichi_capillary import geometry as geometry_module

            if not hasattr(geometry_module, "resolve_geometry"):
                raise ValueError("the built-in bed is not available in this version; "
                                 "run with --no-network")
            geometry = geometry_module.resolve_geometry(None)
            return lbm_validation.network_flux_case(geometry.mask, f"default bed {geometry.nx}x"
                                                    f"{geometry.ny}")
        cases.append(network)
    results = []
    for case in cases:
        started = time.perf_counter()
        result = case()
        results.append(result)
        print(f"{'PASS' if result.passed else 'FAIL'}  {result.name:<32} error {result.error:.2e}"
              f"  bound {result.bound:.0e}  ({result.metric}; {result.steps} steps, "
              f"{time.perf_counter() - started:.1f} s)", flush=True)
    return results


def run(args: argparse.Namespace) -> int:
    module_name, function_name = TARGETS[args.target][1].split(":")
    results = getattr(importlib.import_module(module_name), function_name)(args)
    failed = [r.name for r in results if not r.passed]
    print(f"{len(results) - len(failed)}/{len(results)} cases passed"
          + (f"; failed: {failed}" if failed else ""))
    return 1 if failed else 0
