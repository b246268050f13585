"""The adaptive real-time factor's law: slow down when a consumer lags, speed up when all
keep up, hold in the dead band, forget idle or silent consumers."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from amber.common.errors import ConfigError
from amber.services.sim.adapt import AdaptiveRate, AdaptiveRateConfig, PaceHoldConfig, PaceHolds

CFG = AdaptiveRateConfig(enabled=True, min_factor=1.0, max_factor=32.0, period_s=0.25)


def run(law: AdaptiveRate, latency_wall_s: float, sim_s: float, start: float = 0.0) -> float:
    """Drive the law with a consumer whose every reply takes ``latency_wall_s`` wall s:
    the sim advances at the law's factor, the consumer's last stamp is the sim time of
    ``latency_wall_s`` ago. Returns the sim time reached."""
    sim, wall, dt = start, 0.0, 0.005
    history: list[tuple[float, float]] = []
    while sim < start + sim_s:
        history.append((wall, sim))
        # the newest stamp the consumer has answered: the sim time latency_wall_s ago
        answered = next((s for w, s in reversed(history) if w <= wall - latency_wall_s), None)
        if answered is not None:
            law.observe("consumer", answered, wall)
        law.update(sim, wall)
        sim += dt
        wall += dt / law.factor
    return sim


def test_a_slow_consumer_brings_the_factor_down_to_where_its_lag_fits() -> None:
    law = AdaptiveRate(CFG, initial=32.0)
    run(law, latency_wall_s=0.02, sim_s=60.0)
    # lag ≈ latency × rtf, so the factor settles where 0.02 × rtf is in the dead band
    # (0.075–0.15 sim s): 3.75–7.5, give or take one step of the law.
    assert CFG.lag_low_s / 0.02 * CFG.decrease <= law.factor <= CFG.lag_high_s / 0.02 * CFG.increase
    assert law.decreases > 0


def test_consumers_that_keep_up_let_the_factor_climb_to_its_ceiling() -> None:
    law = AdaptiveRate(CFG, initial=2.0)
    run(law, latency_wall_s=0.0005, sim_s=60.0)
    assert law.factor == CFG.max_factor
    assert law.decreases == 0


def test_the_factor_recovers_when_the_load_goes_away() -> None:
    law = AdaptiveRate(CFG, initial=32.0)
    end = run(law, latency_wall_s=0.05, sim_s=30.0)
    loaded = law.factor
    run(law, latency_wall_s=0.001, sim_s=60.0, start=end)
    assert loaded < 4.0 and law.factor == CFG.max_factor


def test_no_consumer_no_lag_and_an_idle_one_does_not_count() -> None:
    law = AdaptiveRate(CFG, initial=8.0)
    assert law.lag(100.0, 0.0) == 0.0
    law.observe("base_command", 10.0, wall=0.0, active=False)
    assert law.lag(100.0, 0.1) == 0.0
    law.observe("base_command", 99.0, wall=0.1, active=True)
    assert law.lag(100.0, 0.1) == pytest.approx(1.0)


def test_a_silent_consumer_is_forgotten_after_stale_wall_s() -> None:
    law = AdaptiveRate(CFG, initial=8.0)
    law.observe("localization", 50.0, wall=0.0)
    assert law.lag(60.0, CFG.stale_wall_s - 0.01) == pytest.approx(10.0)
    assert law.lag(60.0, CFG.stale_wall_s + 0.01) == 0.0


def test_updates_happen_once_per_period_of_sim_time() -> None:
    law = AdaptiveRate(CFG, initial=8.0)
    law.observe("localization", 0.0, wall=0.0)
    assert law.update(1.0, 0.0) == pytest.approx(8.0 * CFG.decrease)  # lag 1 s > 0.15
    assert law.update(1.1, 0.0) is None  # within the period
    assert law.update(1.25, 0.0) == pytest.approx(8.0 * CFG.decrease**2)


def test_the_dead_band_holds_the_factor() -> None:
    law = AdaptiveRate(CFG, initial=8.0)
    law.observe("localization", 10.0 - 0.1, wall=0.0)  # lag 0.1 s: between low and high
    assert law.update(10.0, 0.0) is None
    assert law.factor == 8.0


@given(
    initial=st.floats(0.1, 100.0),
    lags=st.lists(st.floats(0.0, 5.0), min_size=1, max_size=60),
)
def test_the_factor_always_stays_within_its_bounds(initial: float, lags: list[float]) -> None:
    law = AdaptiveRate(CFG, initial=initial)
    assert CFG.min_factor <= law.factor <= CFG.max_factor
    sim = 0.0
    for lag in lags:
        law.observe("c", sim - lag, wall=0.0)
        law.update(sim, 0.0)
        assert CFG.min_factor <= law.factor <= CFG.max_factor
        sim += CFG.period_s


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ConfigError):
        AdaptiveRateConfig(lag_low_s=0.2, lag_high_s=0.1)
    with pytest.raises(ConfigError):
        AdaptiveRateConfig(decrease=1.2)
    with pytest.raises(ConfigError):
        AdaptiveRateConfig(min_factor=50.0, max_factor=40.0)


def test_rtf_max_turns_adaptation_on_from_the_ceiling_and_a_number_leaves_it_off() -> None:
    import argparse

    from amber.services.sim.node import add_args, config_from_args

    parser = argparse.ArgumentParser()
    add_args(parser)
    adaptive = config_from_args(
        parser.parse_args(["--rtf", "max", "--set", "adaptive.max_factor=30"])
    )
    assert adaptive.adaptive.enabled and adaptive.real_time_factor == 30.0
    fixed = config_from_args(parser.parse_args(["--rtf", "8"]))
    assert not fixed.adaptive.enabled and fixed.real_time_factor == 8.0
    with pytest.raises(SystemExit):
        parser.parse_args(["--rtf", "-1"])


HOLDS = PaceHoldConfig(factor=1.0, max_lease_s=5.0, max_hold_wall_s=100.0)


def test_a_hold_caps_the_pace_until_it_is_released() -> None:
    holds = PaceHolds(HOLDS)
    assert holds.cap(16.0, wall=0.0) == 16.0
    holds.hold("arm_planner", True, 2.0, wall=0.0)
    assert holds.cap(16.0, wall=1.0) == 1.0
    # a factor already under the cap is left alone; "as fast as possible" is capped
    assert holds.cap(0.5, wall=1.0) == 0.5
    assert holds.cap(0.0, wall=1.0) == 1.0
    holds.hold("arm_planner", False, 2.0, wall=1.5)
    assert holds.cap(16.0, wall=1.6) == 16.0


def test_a_hold_lapses_after_its_lease_unless_renewed() -> None:
    holds = PaceHolds(HOLDS)
    holds.hold("arm_planner", True, 2.0, wall=0.0)
    holds.hold("arm_planner", True, 2.0, wall=1.5)  # renewed
    assert holds.active(wall=3.0) == ["arm_planner"]
    assert holds.active(wall=3.6) == []  # 2 s after the last renewal


def test_a_lease_is_cut_to_the_longest_allowed() -> None:
    holds = PaceHolds(HOLDS)
    holds.hold("scan_mission", True, 1e6, wall=0.0)
    assert holds.active(wall=HOLDS.max_lease_s - 0.1) == ["scan_mission"]
    assert holds.active(wall=HOLDS.max_lease_s + 0.1) == []


def test_the_pace_stays_held_while_any_source_holds() -> None:
    holds = PaceHolds(HOLDS)
    holds.hold("arm_planner", True, 2.0, wall=0.0)
    holds.hold("scan_mission", True, 2.0, wall=0.5)
    holds.hold("arm_planner", False, 2.0, wall=1.0)
    assert holds.cap(8.0, wall=1.1) == 1.0
    holds.hold("scan_mission", False, 2.0, wall=1.2)
    assert holds.cap(8.0, wall=1.3) == 8.0


def test_a_source_that_renews_for_ever_is_ignored_until_it_releases() -> None:
    holds = PaceHolds(HOLDS)
    wall = 0.0
    while wall <= HOLDS.max_hold_wall_s + 2.0:
        holds.hold("stuck", True, 2.0, wall=wall)
        wall += 1.0
    assert holds.cap(8.0, wall=wall) == 8.0
    assert holds.overlong == 1
    holds.hold("stuck", False, 2.0, wall=wall)
    holds.hold("stuck", True, 2.0, wall=wall + 1.0)  # a new hold counts again
    assert holds.cap(8.0, wall=wall + 1.5) == 1.0


def test_disabled_holds_are_ignored() -> None:
    holds = PaceHolds(PaceHoldConfig(enabled=False))
    holds.hold("arm_planner", True, 2.0, wall=0.0)
    assert holds.cap(16.0, wall=0.5) == 16.0


def test_bad_hold_parameters_are_refused() -> None:
    with pytest.raises(ConfigError, match="factor"):
        PaceHoldConfig(factor=0.0)
    with pytest.raises(ConfigError, match="max_lease_s"):
        PaceHoldConfig(max_lease_s=-1.0)
