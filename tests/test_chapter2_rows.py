"""The chapter-2 claims table (experiments/results_table.py): its verdicts follow the numbers
they are computed from (hand-made inputs, no simulation)."""

import pytest


@pytest.fixture(scope="module")
def results_table(experiment_import):
    return experiment_import("results_table")


def test_demo_verdict_is_measured(results_table):
    """The Figs. 2.1-2.2 row's verdict (experiments/results_table.py) follows the numbers."""
    start = {"0-1": 32, "1-2": 32, "2-3": 32}
    ok = results_table._demo_verdict({"1": 7.0, "2": 6.9, "3": 7.0}, start,
                                     {"0-1": 0, "1-2": 19, "2-3": 32})
    assert ok.startswith("as claimed") and "lost 100% of its 0-1 bridges" in ok
    sheared = results_table._demo_verdict({"1": 2.0, "2": 5.0, "3": 7.0}, start,
                                          {"0-1": 0, "1-2": 19, "2-3": 32})
    assert sheared.startswith("not as claimed")  # the dry layers slide over each other
    above = results_table._demo_verdict({"1": 7.0, "2": 7.0, "3": 7.0}, start,
                                        {"0-1": 30, "1-2": 0, "2-3": 32})
    assert above.startswith("not as claimed") and "its 1-2 bridges" in above


def test_scatter_near_critical_counts_the_fits(results_table):
    def point(sc, sin, g):
        return {"seed": 0, "rupture_separation": sc, "sin_reduced": sin, "g_c": g}
    wet = {"fits": [{"seed": 0, "C_0.01": 1.0, "C_0.1": 1.0}], "points": [
        point(0.01, 0.1, 13.0), point(0.01, 0.5, 2.0),    # largest off the line nearest theta_c
        point(0.1, 0.1, 10.0), point(0.1, 0.5, 2.5)]}      # largest off it farther away
    assert "in 1 of 2 fits" in results_table._scatter_near_critical_text(wet)
    assert results_table._scatter_near_critical_text({"fits": [], "points": []}) == ""
