"""Gait clock, stand↔trot transitions, swing trajectories and the Raibert foothold planner."""


import numpy as np
import pytest

from controllers import FootholdPlanner, GaitConfig, GaitScheduler, swing_point
from controllers.errors import ConfigError

NOMINAL = np.array([[0.3455, 0.19875, 0.0], [0.3455, -0.19875, 0.0], [-0.3455, 0.19875, 0.0], [-0.3455, -0.19875, 0.0]])


def test_swing_velocity_and_acceleration_are_derivatives_of_position():
    """Finite differences of the swing position match its velocity and acceleration (1e-3
    relative), it starts/ends at the lift-off/touchdown points and reaches the apex."""
    p0, p1, T = np.array([0.0, 0.0, 0.04]), np.array([0.1, 0.02, 0.06]), 0.2
    for apex_at, delay in ((0.5, 0.0), (0.4, 0.25)):
        def pos(s, apex_at=apex_at, delay=delay):
            return swing_point(p0, p1, 0.14, s, T, apex_at, delay)

        assert np.allclose(pos(0.0)[0], p0) and np.allclose(pos(1.0)[0], p1)
        assert pos(apex_at)[0][2] == pytest.approx(0.14)
        h = 1e-5
        for s in np.linspace(0.05, 0.95, 19):
            if abs(s - apex_at) < 2e-3 or abs(s - delay) < 2e-3:
                continue  # the piecewise profiles join there (C1, not C2)
            p_m, p_0, p_p = pos(s - h)[0], pos(s), pos(s + h)[0]
            v_fd = (p_p - p_m) / (2 * h * T)
            a_fd = (p_p - 2 * p_0[0] + p_m) / (h * T) ** 2
            assert np.allclose(p_0[1], v_fd, atol=1e-4)
            assert np.allclose(p_0[2], a_fd, atol=2e-2)


def _scheduler(cfg=None, height=None):
    planner = FootholdPlanner(NOMINAL, 0.04) if height is None else FootholdPlanner(NOMINAL, 0.04, height)
    g = GaitScheduler(cfg or GaitConfig(), planner, 0.01)
    g.reset(np.zeros(2), 0.0, NOMINAL + [0, 0, 0.04])
    return g


def test_stand_trot_stand_switches_only_in_all_stance_windows():
    """Start trotting on command; after the command stops the clock freezes only once all four
    feet are in stance, and no foot is ever in swing while standing."""
    g = _scheduler()
    feet = NOMINAL + [0, 0, 0.04]
    swung = False
    for k in range(300):
        v = 0.3 if 10 <= k < 150 else 0.0
        tg = g.update(v, 0.0, g.base_ref.copy(), g.yaw_ref, np.zeros(2), feet)
        if not g.trotting:
            assert all(t.stance for t in tg)
        else:
            swung |= not all(t.stance for t in tg)
    assert swung and not g.trotting
    assert g.all_stance()


def test_command_deadband_keeps_a_creeping_command_standing():
    """Below the deadband (a learned policy's creep: 5 mm/s and 0.04 rad/s) the robot stands;
    a command above either threshold starts the trot, and a creep after walking stops it."""
    feet = NOMINAL + [0, 0, 0.04]
    g = _scheduler()
    for _ in range(100):
        g.update(0.005, -0.04, g.base_ref.copy(), g.yaw_ref, np.zeros(2), feet)
    assert not g.trotting and g.v == 0.0 and g.omega == 0.0
    for v, w in ((0.02, 0.0), (0.0, 0.06)):
        g = _scheduler()
        g.update(v, w, g.base_ref.copy(), g.yaw_ref, np.zeros(2), feet)
        assert g.trotting
        for _ in range(200):
            g.update(0.004, 0.03, g.base_ref.copy(), g.yaw_ref, np.zeros(2), feet)
        assert not g.trotting
    with pytest.raises(ConfigError, match="start thresholds"):
        GaitConfig(start_threshold_omega=-0.1)


def test_trot_pairs_are_diagonal():
    g = _scheduler()
    g.trotting = True
    for ph in np.linspace(0, 0.99, 50):
        g.phase = ph
        st = [g.leg_phase(i) < g.cfg.duty for i in range(4)]
        assert st[0] == st[3] and st[1] == st[2]  # FL with RR, FR with RL


def test_raibert_foothold_moves_with_velocity_and_yaw():
    """At rest the foothold is the nominal one; v = 0.4 m/s moves it ahead by v·T_stance/2 (+
    extrapolation over the remaining swing); ω > 0 moves the front-left foot backwards-left."""
    cfg = GaitConfig()
    pl = FootholdPlanner(NOMINAL, 0.04)
    still = pl.plan(0, np.zeros(2), 0.0, np.zeros(2), 0.0, np.zeros(2), 0.0, cfg)
    assert np.allclose(still, [0.3455, 0.19875, 0.04])
    fwd = pl.plan(0, np.zeros(2), 0.0, np.array([0.4, 0.0]), 0.0, np.array([0.4, 0.0]), 0.1, cfg)
    assert fwd[0] - still[0] == pytest.approx(0.4 * 0.1 + 0.4 * cfg.stance_time / 2)
    turn = pl.plan(0, np.zeros(2), 0.0, np.zeros(2), 0.6, np.zeros(2), 0.0, cfg)
    assert turn[0] < still[0] and turn[1] > still[1]


def test_foothold_height_follows_terrain_and_avoids_edges():
    """On a 0.1 m step at x = 0.4 the foothold z is step + foot radius, and with edge clearance
    no foothold lands within 9 cm of the riser."""
    step = lambda x, y: np.where(np.asarray(x) >= 0.4, 0.1, 0.0) + 0 * np.asarray(y)
    pl = FootholdPlanner(NOMINAL, 0.04, step)
    assert pl.foot_z(0.6, 0.0) == pytest.approx(0.14)
    assert pl.foot_z(0.2, 0.0) == pytest.approx(0.04)
    cfg = GaitConfig.stairs()
    for base_x in np.linspace(-0.1, 0.2, 13):
        p = pl.plan(0, np.array([base_x, 0.0]), 0.0, np.array([0.2, 0.0]), 0.0, np.array([0.2, 0.0]), 0.1, cfg)
        assert abs(p[0] - 0.4) >= 0.09 - 1e-9, p


def test_gait_config_validated():
    with pytest.raises(ConfigError, match="duty"):
        GaitConfig(duty=0.4)
