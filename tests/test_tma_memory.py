"""perception.tma's slot memory and perception.sequences' schema (numpy only), and the
measurement recorder on one short episode in the simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from perception import InvalidInputError, PoseMeasurement, make_estimator
from perception.estimators import MISSING_BACKENDS
from perception.sequences import SCHEMA, MeasurementSequences
from perception.tma import FEATURES, SlotBuffer, feature_names, to_world

VIEWS = ("forward", "wrist")


def _push(buf, step, view=0, pos=(1.0, 0.0, 0.5), yaw=0.2, T=None):
    buf.push(step, view, pos, yaw, np.diag([1e-4, 1e-4, 1e-4, 1e-2]), 0.002, 0.7, 150, T)


def _pose(x, y, yaw):
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def test_slots_fill_newest_first_and_empty_slots_are_zero():
    buf = SlotBuffer(4, VIEWS)
    _push(buf, 0, 0, (1.0, 0.0, 0.5))
    _push(buf, 1, 1, (1.1, 0.0, 0.5))
    feat, mask, anchor, frame_yaw = buf.features(3, period=math.pi)
    assert feat.shape == (4, len(FEATURES) + 2) and feat.dtype == np.float32
    assert mask.tolist() == [1, 1, 0, 0]
    assert np.allclose(anchor, [1.1, 0.0, 0.5]) and frame_yaw == 0.0
    names = feature_names(VIEWS)
    assert feat[0, names.index("age")] == 2 and feat[1, names.index("age")] == 3
    assert feat[1, names.index("dx")] == pytest.approx(-0.1)
    assert feat[0, names.index("view_wrist")] == 1 and feat[1, names.index("view_forward")] == 1
    assert feat[0, names.index("yaw_cos")] == pytest.approx(math.cos(2 * 0.2))  # k = 2π / π
    assert not feat[2:].any()
    for i in range(6):  # older measurements drop out
        _push(buf, 4 + i)
    assert len(buf) == 4 and buf.features(10, 0.0)[1].sum() == 4


def test_hypothesis_tokens_follow_the_slots_and_are_masked_when_invalid():
    from perception import TargetEstimate

    buf = SlotBuffer(3, VIEWS, ("thm", "kalman"))
    _push(buf, 0, 0, (1.0, 0.0, 0.5))
    held = TargetEstimate(np.array([1.02, 0.01, 0.5]), 0.8, True, 2, "hold", yaw=0.1, yaw_std=0.05)
    feat, mask, _, _ = buf.features(2, math.pi, False, None, [held, TargetEstimate(None, 0.0, False, 0, "none")])
    names = feature_names(VIEWS, ("thm", "kalman"))
    assert feat.shape == (5, len(names)) and mask.tolist() == [1, 0, 0, 1, 0]
    assert feat[3, names.index("dx")] == pytest.approx(0.02) and feat[3, names.index("age")] == 2
    assert feat[3, names.index("hyp_thm")] == 1 and feat[3, names.index("coverage")] == pytest.approx(0.8)
    assert not feat[4].any() and not feat[3, names.index("view_forward")]
    with pytest.raises(InvalidInputError, match="one estimate per hypothesis"):
        buf.features(2, math.pi, False, None, [held])


#: Estimator options the classical policy took after the shipped TMA model was trained: its
#: hypotheses run without them, as in its training (assets/models/tma/README.md says so).
NEWER_THAN_THE_SHIPPED_MODEL = {"thm": {"moving_velocity_gain"}}


def test_the_shipped_config_s_hypotheses_are_the_classical_policy_s_estimators():
    """The training config's hypotheses are the classical policy's estimators with its options,
    less those newer than the shipped model; the shipped model's sidecar holds the config's."""
    pytest.importorskip("pybullet")
    from devigrasp.policies.classical import ESTIMATOR_OPTIONS

    root = Path(__file__).resolve().parents[1]
    hyp = json.loads((root / "configs" / "learning" / "tma_cpu.json").read_text())["model"]["hypotheses"]
    assert hyp
    for name, options in hyp.items():
        newer = NEWER_THAN_THE_SHIPPED_MODEL.get(name, set())
        assert newer <= set(ESTIMATOR_OPTIONS[name]), (name, newer)  # no stale entry
        assert options == {k: v for k, v in ESTIMATOR_OPTIONS[name].items() if k not in newer}, name
    shipped = json.loads((root / "assets" / "models" / "tma" / "tma.onnx.json").read_text())["hypotheses"]
    assert [[n, o] for n, o in hyp.items()] == shipped


def test_ego_frame_turns_and_moves_with_the_arm_base():
    buf = SlotBuffer(2, VIEWS)
    _push(buf, 0, pos=(1.0, 1.0, 0.5), T=_pose(0.0, 0.0, 0.0))
    now = _pose(0.5, 0.0, math.pi / 2)
    feat, _, anchor, frame_yaw = buf.features(1, 0.0, True, now)
    names = feature_names(VIEWS)
    assert frame_yaw == pytest.approx(math.pi / 2)
    # the object 1 m ahead-left of the old base is, seen from the turned base, at (1, -0.5)
    assert feat[0, names.index("rx")] == pytest.approx(1.0) and feat[0, names.index("ry")] == pytest.approx(-0.5)
    assert feat[0, names.index("ego_dx")] == pytest.approx(0.0, abs=1e-6)
    assert feat[0, names.index("ego_dy")] == pytest.approx(0.5)
    assert feat[0, names.index("ego_dyaw")] == pytest.approx(-math.pi / 2)
    assert feat[0, names.index("moving")] == 1 and feat[0, names.index("has_yaw")] == 0
    position, yaw = to_world([0.0, 0.1, 0.0], [1.0, 0.0], anchor, frame_yaw, 0.0)
    assert np.allclose(position, [0.9, 1.0, 0.5]) and yaw == 0.0  # +y of the turned frame is world −x


def test_slot_memory_rejects_bad_input_with_the_valid_choices():
    buf = SlotBuffer(3, VIEWS)
    with pytest.raises(InvalidInputError, match="3 finite"):
        buf.push(0, 0, [1.0, np.nan, 0.0], 0.0, None, 0.0, 1.0, 10)
    with pytest.raises(InvalidInputError, match="4x4"):
        buf.push(0, 0, [1.0, 0.0, 0.0], 0.0, np.eye(3), 0.0, 1.0, 10)
    with pytest.raises(InvalidInputError, match=r"\['forward', 'wrist'\]"):
        buf.view_index("left")
    with pytest.raises(InvalidInputError, match="slots"):
        SlotBuffer(0, VIEWS)


def test_tma_estimator_names_a_missing_model_and_the_install_hint():
    if "tma" in MISSING_BACKENDS:
        with pytest.raises(InvalidInputError, match=r'pip install -e "\.\[onnx\]"'):
            make_estimator("tma")
    else:
        with pytest.raises(InvalidInputError, match="devigrasp train tma"):
            make_estimator("tma", model="/nonexistent/tma.onnx")


def test_sequences_schema_is_checked():
    with pytest.raises(InvalidInputError, match="lack"):
        MeasurementSequences({"step": np.zeros(3)})


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    pytest.importorskip("pybullet")
    from devigrasp.training.measurements import MeasurementGrid, record_measurements

    path = tmp_path_factory.mktemp("rec") / "m.npz"
    grid = MeasurementGrid(objects=["mug_classic_090"], levels=["difficult"], motions=["dq1"], max_steps=10)
    record_measurements(grid, path)
    return path


def test_recorder_writes_the_schema_on_one_short_episode(recorded):
    seqs = MeasurementSequences.load(recorded)
    a = seqs.arrays
    assert set(SCHEMA) <= set(a) and seqs.views == list(VIEWS) and seqs.n_episodes == 1
    n = len(seqs)
    assert 5 <= n <= 10 and a["step"].tolist() == list(range(n))
    assert a["meas_valid"].any() and a["ep_motion"].tolist() == ["dq1"] and a["ep_level"].tolist() == ["difficult"]
    valid = a["meas_valid"]
    assert np.isfinite(a["meas_position"][valid]).all() and np.isnan(a["meas_position"][~valid]).all()
    err = np.linalg.norm(a["meas_position"][valid][:, :2] - np.repeat(a["object_position"][:, None, :2], 2, 1)[valid],
                         axis=1)
    assert err.max() < 0.15  # [m] the measurements are of the object the label names
    assert np.allclose(a["arm_base_world"][:, 3], [0, 0, 0, 1])
    assert json.loads(str(a["meta"]))["estimator"] == "thm"
    ep = seqs.episode(0)
    assert ep["object"] == "mug_classic_090" and len(ep["step"]) == n


def test_recording_with_two_workers_writes_the_same_file_as_one():
    pytest.importorskip("pybullet")
    from devigrasp.training.measurements import MeasurementGrid, record_measurements

    grid = MeasurementGrid(objects=["mug_classic_090", "ball_golf_043"], levels=["difficult"], motions=["static"],
                           max_steps=4)
    one, two = record_measurements(grid).arrays, record_measurements(grid, workers=2).arrays
    assert one["ep_object"].tolist() == ["mug_classic_090", "ball_golf_043"]
    for key in one:
        if key != "meta":
            np.testing.assert_array_equal(one[key], two[key], err_msg=key)
    with pytest.raises(ValueError, match="workers"):
        record_measurements(grid, workers=0)
