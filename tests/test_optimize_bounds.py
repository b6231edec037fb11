"""splintcad.lattice.optimize never makes a lattice worse and bounds its work, saying why it stopped."""

from __future__ import annotations

import numpy as np
from tube_lattice import tube

from splintcad.lattice.measure import measure
from splintcad.lattice.optimize import optimize, score


def _not_worse(draft, res) -> None:
    before, after = measure(draft), measure(res.lattice)
    assert after.closed_holes <= before.closed_holes
    assert after.q_min >= before.q_min - 1e-12
    assert res.score_input == score(draft.vertices, draft.faces, draft.bar_radius_mm)
    assert res.score_output == score(res.lattice.vertices, res.lattice.faces, draft.bar_radius_mm)


def test_a_target_that_would_close_holes_returns_the_input_and_stops_on_growth():
    """Struts of a third of the draft's length would close every hole (inradius < bar radius):
    the split rounds stop at the vertex-growth bound and no state with closed holes is returned."""
    draft, _, _ = tube(nu=16, nv=6, radius=30.0)
    h = float(np.mean(draft.edge_lengths))
    res = optimize(draft, "default", target_length_mm=h / 3)
    _not_worse(draft, res)
    assert res.limit == "vertex growth" and res.stop_reason == "vertex growth"
    assert len(res.lattice.vertices) <= len(draft.vertices) * 1.01  # the split rounds' states all lost


def test_a_wild_time_step_is_never_returned_worse():
    draft, _, _ = tube(nu=16, nv=6, radius=30.0)
    res = optimize(draft, "faithful", dt=2.0, max_steps=12)  # overshoots: the end state is worse
    _not_worse(draft, res)
    assert res.kept == "input" and res.lattice is draft


def test_the_step_budget_bounds_the_work():
    draft, _, _ = tube(nu=16, nv=6, radius=30.0)
    res = optimize(draft, "default", max_total_steps=25)
    assert res.steps <= 25 and res.stop_reason == "budget"
    _not_worse(draft, res)


def test_a_better_state_is_kept_and_scored():
    draft, _, _ = tube(nu=16, nv=6, radius=30.0, phase=0.4)
    rng = np.random.default_rng(3)
    jittered = draft.with_vertices(draft.vertices + rng.normal(scale=1.0, size=draft.vertices.shape))
    res = optimize(jittered, "default")
    _not_worse(jittered, res)
    assert res.kept != "input"
    assert res.score_output[2] < res.score_input[2]  # evener struts
