"""The seed protocol: which scene seeds serve which purpose (``docs/seeds.md``).

A figure is honest only on scenes that no decision was shaped on. Every use of a seed
falls in one range of :data:`SEED_RANGES`:

- ``train``: datasets and training (and the small seeds of unit tests, which measure
  no figure);
- ``dev``: development and tuning: every design decision, threshold and recipe is
  chosen on these, and validation sets for early stopping come from here;
- ``test``: the regression tests' pick-success rates (fast tests from 200,000, slow
  from 250,000), with thresholds measured on the tests' own seeds;
- ``bench``: benchmarks and soak runs (speed and memory, not success);
- ``report``: the figures in the README and ``docs/``; nothing is tuned on them.
  ``fetchbench run`` and the ``eval`` commands start here by default.

Seeds 1000-1019 and 900000+ (the report seeds of earlier versions) were looked at
while the design changed; they now lie in the ``train`` and ``dev`` ranges. The
scenario's name is part of every scene's seed (:func:`sim.scene.scene_seed_sequence`),
so a seed gives each scenario its own scene.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class SeedRange:
    """Seeds ``start`` .. ``stop - 1`` and what they are for."""

    purpose: str
    start: int
    stop: int
    use: str

    def __contains__(self, seed: object) -> bool:
        return isinstance(seed, int) and self.start <= seed < self.stop

    def overlaps(self, start: int, stop: int) -> bool:
        """True when any of ``start`` .. ``stop - 1`` lies in this range."""
        return max(start, self.start) < min(stop, self.stop)

    def describe(self) -> str:
        return f"{self.start:,}-{self.stop - 1:,}"


SEED_RANGES: dict[str, SeedRange] = {r.purpose: r for r in (
    SeedRange("train", 0, 100_000, "datasets and training; unit tests of mechanics"),
    SeedRange("dev", 100_000, 200_000, "development and tuning: every decision, validation "
              "sets for early stopping"),
    SeedRange("test", 200_000, 300_000, "regression tests of pick success (fast 200,000+, "
              "slow 250,000+)"),
    SeedRange("bench", 300_000, 400_000, "benchmarks and soak runs"),
    SeedRange("report", 1_000_000, 2_000_000, "the figures in the README and docs; never "
              "for a decision"),
)}

TRAIN_SEED = SEED_RANGES["train"].start
DEV_SEED = SEED_RANGES["dev"].start
TEST_SEED = SEED_RANGES["test"].start
SLOW_TEST_SEED = 250_000
BENCH_SEED = SEED_RANGES["bench"].start
REPORT_SEED = SEED_RANGES["report"].start
"""Where ``fetchbench run`` and the ``eval`` commands start by default."""


def purpose_of(seed: int) -> str | None:
    """The purpose of the range ``seed`` lies in, or None (outside every range)."""
    return next((r.purpose for r in SEED_RANGES.values() if seed in r), None)


def report_seed_warning(seed_ranges: Iterable[tuple[int, int]], what: str) -> str | None:
    """A warning when ``[start, stop)`` ranges used for ``what`` (a dataset, training,
    tuning) touch the report seeds; None when they do not."""
    report = SEED_RANGES["report"]
    hit = [(a, b) for a, b in seed_ranges if report.overlaps(a, b)]
    if not hit:
        return None
    spans = ", ".join(f"{a}:{b}" for a, b in hit)
    return (f"warning: {what} uses seeds {spans}, which include report seeds "
            f"({report.describe()}): the README's and the docs' figures come from those, so "
            f"no training, tuning or design decision may look at them; use the train "
            f"({SEED_RANGES['train'].describe()}) or dev ({SEED_RANGES['dev'].describe()}) "
            f"range (docs/seeds.md)")


def table_markdown() -> str:
    """The protocol as the markdown table of ``docs/seeds.md``."""
    rows = ["| purpose | seeds | what for |", "|---|---|---|"]
    rows += [f"| `{r.purpose}` | {r.describe()} | {r.use} |" for r in SEED_RANGES.values()]
    return "\n".join(rows)


__all__ = ["BENCH_SEED", "DEV_SEED", "REPORT_SEED", "SEED_RANGES", "SLOW_TEST_SEED",
           "TEST_SEED", "TRAIN_SEED", "SeedRange", "purpose_of", "report_seed_warning",
           "table_markdown"]
