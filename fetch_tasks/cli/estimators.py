"""``fetchbench estimators``: lists the estimators ``fetchbench run --estimator`` can play.

The built-ins, then every estimator an installed package registers in the
``fetchbench.estimators`` entry-point group (:mod:`fetch_tasks.plugins`). ``--check``
also loads each plug-in and checks its interface, as a run would before its first
episode.
"""

from __future__ import annotations

import argparse

from fetch_tasks.plugins import EstimatorPluginError, installed, load_estimator, summary_of


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "estimators", help="list the estimators `fetchbench run --estimator` can play",
        description="Lists the built-in estimators and those installed packages register in "
        "the entry-point group fetchbench.estimators (docs/estimators.md says how to write "
        "and register one). Any other package.module:function returning an estimator works "
        "with --estimator too.")
    p.add_argument("--check", action="store_true",
                   help="also load each plug-in and check its interface (exit 1 if one fails)")
    p.set_defaults(func=_cmd_estimators)


def _cmd_estimators(args: argparse.Namespace) -> int:
    infos = installed()
    width = max(len(i.name) for i in infos)
    failed = 0
    for info in infos:
        if info.origin == "built-in":
            print(f"  {info.name:{width}s}  built-in     {info.summary}")
            continue
        try:
            summary = summary_of(info.name)
            status = ""
            if args.check:
                load_estimator(info.name)
                status = " [ok]"
        except EstimatorPluginError as exc:
            summary, status = "", f" [cannot load: {exc.detail}]"
            failed += 1
        print(f"  {info.name:{width}s}  entry point  {info.target} ({info.distribution})"
              f"{status}" + (f"\n  {'':{width}s}               {summary}" if summary else ""))
    if len(infos) == 2:
        print("no plug-ins installed (docs/estimators.md: how to write and register one)")
    return 1 if failed and args.check else 0
