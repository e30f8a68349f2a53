"""``fetchbench scenarios``: lists the shipped scenarios and suites, or shows one in full."""

from __future__ import annotations

import argparse

import sim
from sim.scenario import load_suite


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios and suites, or show one",
                       description="Lists shipped scenarios and suites. With --show NAME, "
                       "prints the scenario with every default filled in (as YAML).")
    p.add_argument("--show", metavar="NAME_OR_PATH", help="print one scenario in full")
    p.set_defaults(func=_cmd_scenarios)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    import yaml

    if args.show:
        scenario = sim.load_scenario(args.show)
        data = scenario.model_dump(mode="json", exclude={"source"})
        print(f"# {scenario.source}")
        print(yaml.safe_dump(data, sort_keys=False, default_flow_style=None), end="")
        return 0
    scenarios, suites = sim.available_scenarios(), sim.available_suites()
    width = max(map(len, [*scenarios, *suites]))
    print("scenarios:")
    for name in scenarios:
        print(f"  {name:{width}s} {sim.load_scenario(name).description}")
    print("suites:")
    for name in suites:
        print(f"  {name:{width}s} {', '.join(s.name for s in load_suite(name))}")
    return 0
