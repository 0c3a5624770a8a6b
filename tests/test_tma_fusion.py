"""learning.tma_fusion (torch) and its ONNX Runtime path in perception.tma: shapes, masking of
empty slots, export parity within 1e-5, a runtime that imports neither torch nor a simulator,
and a smoke training on synthetic sequences that lowers the loss and resumes."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learning import checkpoint as ckpt
from learning.tma_fusion import TmaFusionConfig, TmaFusionNet, export_onnx, tma_loss
from learning.tma_train import TmaTrainConfig, build_samples, train
from perception.sequences import SCHEMA_VERSION, MeasurementSequences

ROOT = Path(__file__).resolve().parents[1]
CFG = TmaFusionConfig(slots=8, d_model=16, heads=2, layers=1)


def _inputs(n=6, seed=0, cfg=CFG):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, cfg.slots, cfg.n_features, generator=g)
    mask = (torch.rand(n, cfg.slots, generator=g) > 0.4).float()
    mask[:, 0] = 1.0
    mask[0, 1:] = 0.0  # one sequence with a single filled slot
    return x, mask


def _net(seed=0, cfg=CFG):
    torch.manual_seed(seed)
    net = TmaFusionNet(cfg).eval()
    net.set_statistics(torch.rand(cfg.n_features), 0.5 + torch.rand(cfg.n_features), torch.full((3,), 0.02))
    return net


def test_shapes_and_size():
    net = _net()
    pos, cs, lv = net(*_inputs())
    assert pos.shape == (6, 3) and cs.shape == (6, 2) and lv.shape == (6, 4)
    n_params = sum(p.numel() for p in TmaFusionNet(TmaFusionConfig()).parameters())
    assert 5_000 < n_params < 100_000
    with pytest.raises(ValueError, match=r"\(N, 8, 23\)"):
        net(torch.zeros(2, 5, CFG.n_features), torch.ones(2, 5))


def test_garbage_in_empty_slots_changes_nothing():
    net = _net()
    x, mask = _inputs()
    ref = net(x, mask)
    for garbage in (1e6, float("nan"), float("inf")):
        y = x.clone()
        y[mask < 0.5] = garbage
        out = net(y, mask)
        for a, b in zip(ref, out):
            assert torch.equal(a, b)


def test_loss_is_the_gaussian_nll_at_hand_values():
    pos = torch.tensor([[0.01, 0.0, 0.0]])
    lv = torch.tensor([[0.0, 0.0, 0.0, 0.0]])
    loss, parts = tma_loss(pos, torch.tensor([[1.0, 0.0]]), lv, torch.zeros(1, 3), torch.tensor([[0.0, 1.0]]),
                           torch.ones(1), yaw_weight=1.0)
    assert parts["pos_nll"] == pytest.approx(0.5 * 0.01**2)
    assert parts["yaw_nll"] == pytest.approx(1.0, abs=1e-5)  # 1 − cos 90°
    assert float(loss) == pytest.approx(0.5 * 0.01**2 + 1.0, abs=1e-5)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    pytest.importorskip("onnx")  # the exporter writes through it
    pytest.importorskip("onnxruntime")
    net = _net(1)
    path = export_onnx(net, tmp_path_factory.mktemp("onnx") / "tma.onnx")
    return net, path


def test_onnx_export_matches_torch_within_1e_5(exported):
    import onnxruntime as ort

    net, path = exported
    doc = json.loads(path.with_name("tma.onnx.json").read_text())
    assert doc["opset"] >= 17 and doc["slots"] == CFG.slots and doc["views"] == ["forward", "wrist"]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for seed, n in ((0, 1), (1, 5), (2, 33)):
        x, mask = _inputs(n, seed)
        with torch.no_grad():
            ref = [t.numpy() for t in net(x, mask)]
        out = sess.run(None, {"features": x.numpy(), "mask": mask.numpy()})
        for a, b in zip(ref, out):
            assert np.abs(a - b).max() <= 1e-5


_RUNTIME = """
import sys, math, json
import numpy as np
from perception import PoseMeasurement, make_estimator
est = make_estimator("tma", model=sys.argv[1])
T = np.eye(4)
for t in range(12):
    est.set_ego(T)
    m = PoseMeasurement(np.array([1.0, 0.1, 0.5]), 0.3, np.eye(4) * 1e-4, 0.002, 0.8, t % 3 != 0, 120,
                        "forward", 0.16 * t, "180")
    e = est.update([m if m.valid else None, None], 0.16 * t)
print(json.dumps({"position": e.position.tolist(), "yaw": e.yaw, "valid": e.valid,
                  "modules": sorted({k.split('.')[0] for k in sys.modules})}))
"""


def test_runtime_imports_neither_torch_nor_a_simulator(exported):
    _, path = exported
    out = subprocess.run([sys.executable, "-c", _RUNTIME, str(path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert not {"torch", "pybullet", "devigrasp", "learning"} & set(doc["modules"])
    assert "onnxruntime" in doc["modules"] and doc["valid"]
    assert np.isfinite(doc["position"]).all() and -math.pi / 2 <= doc["yaw"] < math.pi / 2


def test_runtime_estimate_is_the_torch_models(exported):
    """The estimator's world position is the anchor plus the network's offset (no ego)."""
    from perception import PoseMeasurement, make_estimator
    from perception.tma import SlotBuffer

    net, path = exported
    est = make_estimator("tma", model=path)
    ms = [PoseMeasurement(np.array([1.0 + 0.01 * t, 0.1, 0.5]), 0.1 * t, np.eye(4) * 1e-4, 0.002, 0.8, True, 100,
                          "wrist", 0.16 * t, "none") for t in range(3)]
    buf = SlotBuffer(CFG.slots, CFG.views)
    for t, m in enumerate(ms):
        est.set_ego(np.eye(4))
        e = est.update([None, m], 0.16 * t)
        buf.push_measurement(t, m, np.eye(4))
    feat, mask, anchor, _ = buf.features(2, 2 * math.pi, False, np.eye(4))
    with torch.no_grad():
        pos, _, _ = net(torch.from_numpy(feat)[None], torch.from_numpy(mask)[None])
    assert np.allclose(e.position, anchor + pos[0].numpy(), atol=1e-5)
    with pytest.raises(Exception, match="set_ego"):
        make_estimator("tma", model=path).update([None, ms[0]], 0.0)


def _synthetic(path, episodes=6, steps=25, seed=0):
    """Episodes of a still object seen by two views with 1 cm noise and dropouts."""
    rng = np.random.default_rng(seed)
    N, V = episodes * steps, 2
    truth = np.repeat(rng.uniform([0.5, -0.2, 0.4], [1.5, 0.2, 0.7], (episodes, 3)), steps, axis=0)
    yaw = np.repeat(rng.uniform(-math.pi / 2, math.pi / 2, episodes), steps)
    valid = rng.random((N, V)) > 0.3
    pos = truth[:, None] + rng.normal(0.0, 0.01, (N, V, 3))
    pos[~valid] = np.nan
    myaw = yaw[:, None] + rng.normal(0.0, 0.1, (N, V))
    cov = np.broadcast_to(np.diag([1e-4, 1e-4, 1e-4, 1e-2]), (N, V, 4, 4)).copy()
    ab = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
    ab[:, 0, 3] = np.tile(np.linspace(0.0, 0.5, steps), episodes)
    E = episodes
    a = {"views": np.array(["forward", "wrist"]), "meas_valid": valid, "meas_position": pos.astype(np.float32),
         "meas_yaw": myaw.astype(np.float32), "meas_cov": cov.astype(np.float32),
         "meas_residual": np.full((N, V), 0.002, np.float32), "meas_coverage": np.full((N, V), 0.7, np.float32),
         "meas_pixels": np.full((N, V), 100, np.int32), "deg_dropout": ~valid, "deg_occlusion": np.zeros((N, V), bool),
         "deg_removed": np.zeros((N, V), np.int32), "deg_noisy": np.zeros((N, V), np.int32),
         "step": np.tile(np.arange(steps), episodes).astype(np.int32), "time": np.tile(np.arange(steps) * 0.16, episodes),
         "arm_base_world": ab, "base_velocity": np.zeros((N, 2), np.float32), "moving": np.zeros(N, bool),
         "object_position": truth, "object_yaw": yaw, "est_valid": np.ones(N, bool),
         "est_position": truth.astype(np.float32), "est_yaw": yaw.astype(np.float32),
         "episode": np.repeat(np.arange(E), steps).astype(np.int32), "ep_offset": np.arange(E + 1) * steps,
         "ep_seed": np.arange(E), "ep_level": np.array(["hard"] * E), "ep_motion": np.array(["static"] * E),
         "ep_object": np.array(["box"] * E), "ep_category": np.array(["box"] * E),
         "ep_symmetry": np.array(["180"] * E), "ep_success": np.ones(E, bool),
         "meta": np.array(json.dumps({"schema_version": SCHEMA_VERSION}))}
    return MeasurementSequences(a).save(path)


def test_smoke_training_lowers_the_loss_and_resumes(tmp_path):
    pytest.importorskip("onnx")  # the run ends with the export
    data = _synthetic(tmp_path / "seq.npz")
    samples = build_samples(MeasurementSequences.load(data), CFG)
    assert samples["features"].shape[1:] == (CFG.slots, CFG.n_features) and len(samples["mask"]) > 100
    cfg = TmaTrainConfig(data=[str(data)], model=CFG.to_dict(), epochs=6, batch_size=32, learning_rate=3e-3,
                         val_fraction=0.2)
    out = tmp_path / "run"
    path = train(cfg, out)
    rows = list(csv.DictReader(open(out / "log.csv")))
    loss = [float(r["train_loss"]) for r in rows]
    assert len(rows) == 6 and loss[-1] < loss[0] - 1.0
    assert float(rows[-1]["val_pos_mm"]) < 30.0
    assert path.exists() and (out / "stats.json").exists()
    table = json.loads((out / "eval.json").read_text())
    assert table[0]["group"] == "all" and table[0]["samples"] == int(rows[-1]["val_samples"])
    assert table[0]["tma_med_mm"] == pytest.approx(float(rows[-1]["val_pos_med_mm"]), rel=1e-4)
    assert "| all | all |" in (out / "eval.md").read_text()
    if importlib.util.find_spec("matplotlib") is not None:
        assert (out / "curves.png").stat().st_size > 1000
    model, doc = ckpt.load(out / "tma.pt", "tma")
    assert doc["kind"] == "tma" and model.config.slots == CFG.slots
    with pytest.raises(ValueError, match="--resume"):
        train(cfg, out)
    cfg.epochs = 8
    train(cfg, out, resume=True)
    rows = list(csv.DictReader(open(out / "log.csv")))
    assert [int(r["epoch"]) for r in rows] == list(range(8))


def test_training_config_names_bad_keys_and_missing_data(tmp_path):
    with pytest.raises(ValueError, match="unknown TMA training config keys"):
        TmaTrainConfig.from_dict({"kind": "tma", "epoch": 3})
    with pytest.raises(ValueError, match="record-measurements"):
        TmaTrainConfig(data=[str(tmp_path / "none_*.npz")]).data_files()
    TmaTrainConfig.load(ROOT / "configs" / "learning" / "tma_cpu.json")


def test_the_classical_policy_runs_on_the_tma_estimator_and_feeds_it_ego_motion(exported):
    """``--policy tma`` is the classical policy fed by the learned fusion: the exported model
    takes ego-motion, so an episode that did not hand it the arm base each step would raise."""
    pytest.importorskip("pybullet")
    from devigrasp.training.measurements import MeasurementGrid, record_measurements

    net, path = exported
    grid = MeasurementGrid(objects=["mug_classic_090"], levels=["none"], motions=["static"], max_steps=6,
                           estimator="tma", model=str(path))
    a = record_measurements(grid).arrays
    assert net.config.ego and a["meas_valid"].any()
    answered = a["est_valid"]
    assert answered.any() and np.isfinite(a["est_position"][answered]).all()


def test_bench_names_what_the_tma_row_needs(tmp_path):
    pytest.importorskip("onnxruntime")
    from devigrasp.bench import BenchConfig, BenchConfigError

    with pytest.raises(BenchConfigError, match=r"nothing.onnx.json beside it.*--checkpoint tma="):
        BenchConfig(policies=["tma"], levels=["none"], checkpoints={"tma": str(tmp_path / "nothing.onnx")})
    with pytest.raises(BenchConfigError, match="not a learned policy"):
        BenchConfig(policies=["thm"], levels=["none"], checkpoints={"tma": str(tmp_path / "nothing.onnx")})


def test_hypothesis_token_order_survives_the_checkpoint_and_the_sidecar(tmp_path):
    """A JSON writer that sorts keys must not reorder the tokens the network was trained on."""
    pytest.importorskip("onnx")
    hyp = {"thm": {"inertia": 30.0}, "kalman": {"r0": 0.045}}
    net = _net(0, TmaFusionConfig(slots=4, d_model=16, heads=2, layers=1, hypotheses=hyp))
    ckpt.save(tmp_path / "m.pt", "tma", net, {})
    back, _ = ckpt.load(tmp_path / "m.pt", "tma")
    assert list(back.config.hypotheses) == ["thm", "kalman"] and back.config.tokens == 6
    path = export_onnx(back, tmp_path / "m.onnx")
    doc = json.loads(path.with_name("m.onnx.json").read_text())
    assert [h[0] for h in doc["hypotheses"]] == ["thm", "kalman"]
    assert doc["features"][-2:] == ["hyp_thm", "hyp_kalman"]


def test_the_step_to_step_term_is_zero_on_the_truth_and_trains(tmp_path):
    from learning.tma_train import _concat, _smooth_loss

    samples = _concat([build_samples(MeasurementSequences.load(_synthetic(tmp_path / "seq.npz")), CFG)])
    assert (samples["prev"] >= -1).all() and (samples["prev"] >= 0).sum() > 50
    t = {k: torch.from_numpy(samples[k]) for k in ("features", "mask", "target_position", "prev", "anchor",
                                                   "frame_yaw")}
    net = _net(0)
    idx = torch.arange(len(samples["prev"]))
    assert float(_smooth_loss(net, t, idx, t["target_position"])) > 0  # the net's step before is not the truth
    net.forward = lambda f, m: (t["target_position"][_row(f, t["features"])], None, None)  # a perfect net
    assert float(_smooth_loss(net, t, idx, t["target_position"])) == pytest.approx(0.0, abs=1e-6)
    cfg = TmaTrainConfig(data=[str(tmp_path / "seq.npz")], model=CFG.to_dict(), epochs=2, batch_size=32,
                         val_fraction=0.2, smooth_weight=1.0)
    train(cfg, tmp_path / "run")
    rows = json.loads((tmp_path / "run" / "eval.json").read_text())
    assert math.isfinite(rows[0]["tma_step_mm"])


def _row(features, all_features):
    """Indices of ``features``' rows in ``all_features`` (for a stand-in network)."""
    flat = all_features.reshape(len(all_features), -1)
    return torch.stack([torch.nonzero((flat == f.reshape(1, -1)).all(dim=1))[0, 0] for f in features])


def test_the_estimate_takes_the_thm_hypothesis_s_yaw_while_it_has_one(tmp_path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from perception import PoseMeasurement, make_estimator

    hyp = {"thm": {"inertia": 30.0}}
    net = _net(0, TmaFusionConfig(slots=4, d_model=16, heads=2, layers=1, hypotheses=hyp))
    path = export_onnx(net, tmp_path / "m.onnx")
    tma, thm, own = make_estimator("tma", model=path), make_estimator("thm", inertia=30.0), \
        make_estimator("tma", model=path, yaw_from=None)
    for t in range(4):
        m = PoseMeasurement(np.array([1.0, 0.1, 0.5]), 0.3 + 0.01 * t, np.eye(4) * 1e-4, 0.002, 0.8, True, 100,
                            "wrist", 0.16 * t, "none")
        for est in (tma, own):
            est.set_ego(np.eye(4))
        a, b, c = tma.update([None, m], 0.16 * t), thm.update([None, m], 0.16 * t), own.update([None, m], 0.16 * t)
    assert a.yaw == pytest.approx(b.yaw) and a.yaw_std == pytest.approx(b.yaw_std)
    assert c.yaw == pytest.approx(own._net_yaw) and np.allclose(a.position, c.position)
