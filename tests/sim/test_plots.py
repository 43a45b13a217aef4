"""The figures a reader looks at, checked by their artists: labels on every panel, marks
not clipped, what hides behind what said, the onset and the injector marked, the operating
point and AUC on the ROC, runs counted in whole numbers."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from onboard.runtime.resources import model_path
from sim_harness.detectors.datagen import RunSpec, generate
from sim_harness.detectors.evaluate import evaluate, evaluation_figures
from sim_harness.detectors.train import matrix
from sim_harness.experiments.pool import job, run_jobs
from sim_harness.model.traffic import TrafficLevel
from sim_harness.plan.scenarios import scenario
from sim_harness.reporting.plots import _pyplot, coinciding, compare_figures
from tests.support.runs import s1_runs


def _runs(detector: str | None = None) -> dict:
    names = ("none", "rule", "game_am10", "game_am30")
    if detector is None:  # seed 0 of the session's S1 runs
        shared = s1_runs()
        return {n: shared[n][0] for n in names}
    results = run_jobs([job("S1", n, 0, {"detector.model": detector}) for n in names],
                       progress=lambda _: None)
    return dict(zip(names, results, strict=True))


def _texts(fig: Any) -> list[str]:
    return [t.get_text() for t in fig.texts] + [t.get_text() for ax in fig.axes
                                                for t in ax.texts]


def _legend(ax: Any) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_gap_and_equilibrium_figures() -> None:
    gap, eq = compare_figures(_runs(), "S1 seed 0")
    whole, zoom = gap.axes
    assert whole.get_ylabel() and zoom.get_ylabel() == whole.get_ylabel()
    crosses = [ln for ln in whole.lines if ln.get_marker() == "x"]
    assert crosses and not any(ln.get_clip_on() for ln in crosses)  # none clipped at y = 0
    assert "attack onset" in _legend(whole)
    assert eq is not None
    for ax in eq.axes:
        assert "attack onset" in _legend(ax)
    assert any("P(a) = 1 before the onset" in t for t in _texts(eq))
    for fig in (gap, eq):
        _pyplot().close(fig)


def test_a_curve_that_hides_another_is_named() -> None:
    """With the early detector the rule and the game drive the same trajectory."""
    runs = _runs(str(model_path("residual_cusum")))
    gap, eq = compare_figures(runs, "S1 seed 0")
    assert any("the same curve: rule = game_am10 = game_am30" in t for t in _texts(gap))
    assert coinciding({"a": np.arange(3.0), "b": np.arange(3.0), "c": np.ones(3)}) == [["a",
                                                                                        "b"]]
    for fig in (gap, eq):
        if fig is not None:
            _pyplot().close(fig)


def test_roc_has_its_operating_point_and_auc_and_the_delays_count_runs() -> None:
    from onboard.core.config import CycleConfig
    from onboard.runtime.onnx_scorer import OnnxScorer

    specs = [RunSpec(31_000 + i, TrafficLevel.LIGHT, distance_m=1500.0, onset_m=1400.0)
             for i in range(2)]
    columns, _ = generate(specs, workers=2)
    scorer = OnnxScorer(model_path("residual_cusum"), CycleConfig().window)
    scores = scorer.score_batch(matrix(columns, scorer.card.features))
    metrics = evaluate(scores, scorer.threshold, columns)
    roc_fig, delay_fig = evaluation_figures({"residual_cusum": (scores, columns, metrics)},
                                            "gamma 0.001, 2 runs", {"residual_cusum": 0.5})
    roc, pr = roc_fig.axes
    assert any("AUC" in t for t in _legend(roc))
    assert sum(ln.get_marker() == "o" for ln in roc.lines) == 1  # the threshold's point
    assert sum(ln.get_marker() == "o" for ln in pr.lines) == 1
    assert "gamma 0.001, 2 runs" in roc_fig._suptitle.get_text()
    (ax,) = delay_fig.axes
    assert ax.get_title() and ax.yaxis.get_major_locator()._integer
    assert all(float(v).is_integer() for v in ax.get_yticks())
    for fig in (roc_fig, delay_fig):
        _pyplot().close(fig)


def test_the_demo_figure_marks_the_injector() -> None:
    """The live demo's figure from a live-driver run in virtual time (the parity test's
    parts) with an injector's attach and detach given in scenario time."""
    from sim_harness.live.demo import demo_figure
    from sim_harness.live.harness import LiveConfig, LiveWorld
    from sim_harness.model.platoon import VirtualClock
    from sim_harness.plan.scenarios import defence_for
    from sim_harness.virtual.world import CoreModes, InProcessLink, run

    sc = scenario("S1")
    defence = defence_for("game_am30", seed=0)
    live = LiveWorld(LiveConfig(sc.world), link=InProcessLink(sc.attack, 0, 4),
                     modes=CoreModes(defence, 0, 4, 3), clock=VirtualClock()).run()
    virtual = run(sc.world, sc.attack, defence, 0)
    fig = demo_figure({"game": {"result": live, "virtual": virtual,
                                "injector": {"attached": [18.0], "detached": [40.0]}}}, 3)
    labels = _legend(fig.axes[0])
    assert {"injector attached", "injector detached"} <= set(labels)
    assert any(lbl.startswith("attack onset") for lbl in labels)
    _pyplot().close(fig)
