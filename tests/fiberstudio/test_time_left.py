"""``pack``'s progress bar estimate of the time a round has left (``fiberstudio.jobs.pack.StepProgress``): the
force's running minimum extrapolated to the stop limit, never beyond the round's own steps left."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from fiberstudio.jobs.pack import StepProgress


def progress(limit: float, left: int | None) -> StepProgress:
    runner = SimpleNamespace(packer=SimpleNamespace(stop_limit=lambda: limit, step_count=0), max_steps=10_000,
                             round_steps_left=left)
    return StepProgress(runner, quiet=True)


def feed(p: StepProgress, forces, seconds_per_step: float = 0.01) -> None:
    for i, f in enumerate(forces):
        p.tail.append((float(i), float(f), i * seconds_per_step))


def test_an_exponential_decay_is_extrapolated_to_the_limit():
    # f = 100 e^(-0.01 s): from f(99) it reaches the limit 10 after ln(100 e^-0.99 / 10) / 0.01 steps
    p = progress(10.0, left=5000)
    feed(p, [100.0 * math.exp(-0.01 * s) for s in range(100)])
    want = (math.log(100.0 * math.exp(-0.99)) - math.log(10.0)) / 0.01 * 0.01
    assert p.time_left() == f"{want:.0f}s"


def test_noise_above_the_trend_does_not_move_the_estimate():
    """Spikes above the running minimum (a step that jostles) leave it as the clean decay's."""
    p, q = progress(10.0, left=5000), progress(10.0, left=5000)
    clean = [100.0 * math.exp(-0.01 * s) for s in range(100)]
    feed(p, clean)
    feed(q, [f * (3.0 if s % 7 == 3 else 1.0) for s, f in enumerate(clean)])
    assert p.time_left() == q.time_left()


@pytest.mark.parametrize("forces", [[50.0] * 100, [50.0 - 0.001 * s for s in range(100)]])
def test_a_plateau_is_bounded_by_the_rounds_steps_left(forces):
    p = progress(10.0, left=300)
    feed(p, forces)
    assert p.time_left() == "<=3s"  # 300 steps of 0.01 s: the round ends by its budget or its stall rule


def test_met_too_early_and_between_rounds():
    p = progress(10.0, left=100)
    feed(p, [9.0] * 30)
    assert p.time_left() == "0s"
    p = progress(10.0, left=100)
    feed(p, [50.0] * 10)
    assert p.time_left() == "?"  # fewer than 20 steps
    p = progress(10.0, left=None)
    feed(p, [50.0] * 100)
    assert p.time_left() == "?"  # no round in progress, no decrease
