"""The recorded frame set: its file format, the shipped ``tests/data/frames.npz`` and the
``devigrasp frames`` command that writes it.

Everything but the last test reads files with the perception package alone (no simulator).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from perception import CameraFrame, DegradationInfo, InvalidInputError, default_intrinsics, look_at
from perception.frameset import FORMAT_VERSION, FrameRecord, FrameSet

SHIPPED = Path(__file__).parent / "data" / "frames.npz"
CATEGORIES = ("bowl", "ball", "box", "bottle", "mug", "tool")
LEVELS = ("none", "difficult", "hard")


def _synthetic(n: int = 6, seed: int = 0) -> FrameSet:
    """A small set with random images; depths exact in float16."""
    rng = np.random.default_rng(seed)
    K = default_intrinsics()
    records = []
    for i in range(n):
        mask = rng.random((54, 96)) < 0.2
        depth = rng.uniform(0.2, 2.5, (54, 96)).astype(np.float16).astype(np.float32)
        depth[rng.random((54, 96)) < 0.05] = 0.0
        T_wc = look_at([0.0, 0.1 * i, 0.8], [1.5, 0.0, 0.5])
        T_wo = np.eye(4)
        c, s = np.cos(0.3 * i), np.sin(0.3 * i)
        T_wo[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T_wo[:3, 3] = [1.5, 0.02 * i, 0.5]
        info = (DegradationInfo(dropout=True, removed_pixels=40) if i % 3 == 0 else
                DegradationInfo(occlusion=True, occlusion_rect=(3, 4, 5, 6), noisy_pixels=100, removed_pixels=30))
        obj = "cube" if i % 2 else "ring"
        records.append(FrameRecord(
            CameraFrame(mask, depth, K, T_wc, view="forward" if i % 2 else "wrist", time=0.16 * i),
            T_wo, obj, "box" if obj == "cube" else "bowl", "hard" if i < 3 else "none", 7 + i, 4 * i, 0.5, info))
    cube_v = np.array([[x, y, z] for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (0.0, 0.06)])
    cube_f = np.array([[0, 1, 2], [1, 3, 2], [4, 5, 6], [5, 7, 6]])
    meshes = {"cube": (cube_v, cube_f), "ring": (cube_v * 2, cube_f[:2])}
    sizes = {"cube": [0.06, 0.06, 0.06], "ring": [0.12, 0.12, 0.12]}
    return FrameSet(records, meshes, sizes, meta={"note": "synthetic"})


def _assert_same(a: FrameSet, b: FrameSet, depth_exact: bool = True) -> None:
    assert len(a) == len(b)
    assert a.meta == b.meta
    for ra, rb in zip(a, b):
        np.testing.assert_array_equal(ra.frame.mask, rb.frame.mask)
        if depth_exact:
            np.testing.assert_array_equal(ra.frame.depth, rb.frame.depth)
        np.testing.assert_array_equal(ra.frame.K, rb.frame.K)
        np.testing.assert_array_equal(ra.frame.T_world_camera, rb.frame.T_world_camera)
        np.testing.assert_array_equal(ra.T_world_object, rb.T_world_object)
        assert (ra.frame.view, ra.frame.time, ra.object, ra.category, ra.level, ra.seed, ra.step, ra.table_height) == \
            (rb.frame.view, rb.frame.time, rb.object, rb.category, rb.level, rb.seed, rb.step, rb.table_height)
        assert ra.degradation == rb.degradation
    assert sorted(a.meshes) == sorted(b.meshes) and sorted(a.sizes) == sorted(b.sizes)
    for k in a.meshes:
        np.testing.assert_array_equal(a.meshes[k][0], b.meshes[k][0])
        np.testing.assert_array_equal(a.meshes[k][1], b.meshes[k][1])
        np.testing.assert_array_equal(a.sizes[k], b.sizes[k])


@pytest.mark.parametrize("depth_dtype", ["float16", "float32"])
def test_round_trip_keeps_every_field(tmp_path, depth_dtype):
    fs = _synthetic()
    path = fs.save(tmp_path / "set.npz", depth_dtype=depth_dtype)
    assert path == tmp_path / "set.npz" and [p.name for p in tmp_path.iterdir()] == ["set.npz"]  # no temp left
    back = FrameSet.load(path)
    _assert_same(fs, back)
    assert back[0].frame.depth.dtype == np.float32 and back[0].T_world_object.dtype == np.float64


def test_float16_depth_is_within_its_spacing(tmp_path):
    fs = _synthetic(2)
    rng = np.random.default_rng(1)
    r = fs.records[0]
    depth = rng.uniform(0.05, 3.0, (54, 96)).astype(np.float32)
    fs.records[0] = FrameRecord(r.frame.with_images(r.frame.mask, depth), r.T_world_object, r.object, r.category,
                                r.level, r.seed, r.step, r.table_height, r.degradation)
    back = FrameSet.load(fs.save(tmp_path / "set.npz"))
    err = np.abs(back[0].frame.depth - depth)
    assert err.max() <= 2 ** -11 * 2  # half the float16 spacing in [2, 4) m: 1 mm


def test_select_filters_and_refuses_absent_values():
    fs = _synthetic()
    assert len(fs.select()) == len(fs) == 6
    assert {r.level for r in fs.select(level="hard")} == {"hard"} and len(fs.select(level="hard")) == 3
    assert all(r.view == "wrist" and r.category == "bowl" for r in fs.select(category="bowl", view="wrist"))
    assert [r.step for r in fs.select(object="cube", level="none")] == [12, 20]
    assert [r.step for r in fs.select(dropped=True)] == [0, 12]
    assert [r for r in fs] == fs.records
    with pytest.raises(InvalidInputError, match="present"):
        fs.select(category="mugs")
    with pytest.raises(InvalidInputError, match="level"):
        fs.select(level="medium")


def test_construction_validates():
    fs = _synthetic(2)
    r = fs.records[0]
    with pytest.raises(InvalidInputError, match="rigid"):
        FrameRecord(r.frame, np.diag([2.0, 1, 1, 1]), "cube", "box", "none", 0, 0, 0.5)
    with pytest.raises(InvalidInputError, match="sizes lacks"):
        FrameSet(fs.records, fs.meshes, {"cube": [0.06, 0.06, 0.06]})
    with pytest.raises(InvalidInputError, match="faces"):
        FrameSet([], {"bad": (np.zeros((3, 3)), np.array([[0, 1, 5]]))}, {})


def _write(path: Path, arrays: dict) -> Path:
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


def test_load_refuses_a_missing_key(tmp_path):
    arrays = _synthetic().to_arrays()
    del arrays["T_world_object"]
    with pytest.raises(InvalidInputError, match="missing keys.*T_world_object"):
        FrameSet.load(_write(tmp_path / "a.npz", arrays))


def test_load_refuses_another_version(tmp_path):
    arrays = _synthetic().to_arrays()
    arrays["version"] = np.array(FORMAT_VERSION + 1)
    with pytest.raises(InvalidInputError, match=f"version {FORMAT_VERSION + 1}"):
        FrameSet.load(_write(tmp_path / "a.npz", arrays))
    arrays["format"] = np.array("something-else")
    with pytest.raises(InvalidInputError, match="not a frame set"):
        FrameSet.load(_write(tmp_path / "b.npz", arrays))


def test_load_refuses_mismatched_shapes(tmp_path):
    arrays = _synthetic().to_arrays()
    arrays["depth"] = arrays["depth"][:, :, :90]
    with pytest.raises(InvalidInputError, match=r"depth has shape \(6, 54, 90\)"):
        FrameSet.load(_write(tmp_path / "a.npz", arrays))
    arrays = _synthetic().to_arrays()
    arrays["seed"] = arrays["seed"][:4]
    with pytest.raises(InvalidInputError, match="seed has shape"):
        FrameSet.load(_write(tmp_path / "b.npz", arrays))
    arrays = _synthetic().to_arrays()
    arrays["mesh_faces"] = arrays["mesh_faces"][:-1]
    with pytest.raises(InvalidInputError, match="mesh_faces"):
        FrameSet.load(_write(tmp_path / "c.npz", arrays))


def test_load_refuses_a_truncated_or_foreign_file(tmp_path):
    good = _synthetic().save(tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(InvalidInputError, match="cut.npz.*corrupt or truncated"):
        FrameSet.load(tmp_path / "cut.npz")
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(InvalidInputError, match="text.npz"):
        FrameSet.load(tmp_path / "text.npz")
    with pytest.raises(FileNotFoundError):
        FrameSet.load(tmp_path / "absent.npz")


def test_save_leaves_the_old_file_when_it_fails(tmp_path, monkeypatch):
    path = _synthetic(2).save(tmp_path / "set.npz")
    before = path.read_bytes()
    with pytest.raises(InvalidInputError):
        _synthetic().save(path, depth_dtype="float8")

    def write_half_then_fail(f, **arrays):
        f.write(before[: len(before) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", write_half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        _synthetic().save(path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["set.npz"]


# -- the shipped set ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def shipped() -> FrameSet:
    return FrameSet.load(SHIPPED)


def test_shipped_set_covers_every_category_and_level(shipped):
    assert SHIPPED.stat().st_size < 6e6
    assert shipped.image_shape == (54, 96)
    assert set(shipped.values("category")) == set(CATEGORIES)
    assert set(shipped.values("level")) == set(LEVELS)
    assert set(shipped.values("view")) == {"forward", "wrist"}
    for level in LEVELS:
        for category in CATEGORIES:
            assert len(shipped.select(category=category, level=level)) >= 10, (level, category)
    for name in ("mug_classic_090", "box_block_060", "tool_hammer_220", "bowl_soup_140", "bottle_oval_250",
                 "ball_050"):
        assert shipped.select(object=name) and name in shipped.meshes and name in shipped.sizes
    for rec in shipped:
        assert rec.frame.mask.shape == rec.frame.depth.shape == (54, 96)
        R = rec.T_world_object[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-6)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-6)
        assert rec.frame.mask.any() or rec.degradation.removed_pixels > 0


def test_shipped_degradations_are_flagged(shipped):
    assert not any(r.degradation.dropout or r.degradation.removed_pixels or r.degradation.noisy_pixels
                   for r in shipped.select(level="none"))
    for level in ("difficult", "hard"):
        dropped = shipped.select(level=level, dropped=True)
        assert len(dropped) >= 20, level
        assert all(not r.frame.mask.any() and r.degradation.removed_pixels > 0 for r in dropped)
        assert any(r.degradation.occlusion for r in shipped.select(level=level))


def test_shipped_masks_lie_on_the_true_object(shipped):
    """Undegraded target pixels back-project into the object's box at its true pose: the
    cameras, depths and poses agree (within 1.5 cm, float16 depth and pixel footprint)."""
    checked = 0
    for rec in shipped.select(level="none"):
        f = rec.frame
        v, u = np.nonzero(f.mask & (f.depth > 0))
        if len(u) < 5:
            continue
        z = f.depth[v, u].astype(np.float64)
        K = f.K
        pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)])
        po = (np.linalg.inv(rec.T_world_object) @ f.T_world_camera @ pc)[:3].T
        lo, hi = shipped.meshes[rec.object][0].min(0) - 0.015, shipped.meshes[rec.object][0].max(0) + 0.015
        inside = np.all((po >= lo) & (po <= hi), axis=1)
        assert inside.mean() > 0.95, (rec.object, rec.view, rec.step, inside.mean())
        checked += 1
    assert checked >= 100


# -- the recorder ------------------------------------------------------------------------------
def test_frames_command_records_one_short_episode(tmp_path, capsys):
    pytest.importorskip("pybullet")
    from devigrasp.cli import main

    out = tmp_path / "few.npz"
    rc = main(["frames", "--out", str(out), "--objects", "ball_050", "--levels", "hard", "--max-steps", "8",
               "--every", "2", "--max-frames-per-episode", "6", "--seed", "3", "--quiet"])
    assert rc == 0 and [p.name for p in tmp_path.iterdir()] == ["few.npz"]
    fs = FrameSet.load(out)
    assert 1 <= len(fs) <= 6
    assert fs.values("object") == ["ball_050"] and fs.values("level") == ["hard"]
    assert all(r.step % 2 == 0 and r.step <= 8 for r in fs)
    assert len({r.seed for r in fs}) == 1 and fs.meta["seed"] == 3
    np.testing.assert_allclose(fs.sizes["ball_050"], [0.05, 0.05, 0.05])
    assert capsys.readouterr().out == ""
    assert main(["frames", "--out", str(out), "--levels", "hardest"]) == 2
    assert "valid: none, easy" in capsys.readouterr().err


def test_frames_command_writes_nothing_on_bad_arguments(tmp_path, capsys):
    pytest.importorskip("pybullet")
    from devigrasp.cli import main

    out = tmp_path / "x.npz"
    assert main(["frames", "--out", str(out), "--objects", "mug_classic_09"]) == 2
    assert "mug_classic_090" in capsys.readouterr().err
    assert main(["frames", "--out", str(out), "--objects", "seen", "--per-category", "0"]) == 2
    assert main(["frames", "--out", str(out), "--policy", "teacher"]) == 2
    assert "oracle, raw" in capsys.readouterr().err
    assert main(["frames", "--out", str(out), "--every", "0"]) == 2
    assert not out.exists() and not list(tmp_path.iterdir())


def test_archive_is_a_plain_npz(tmp_path):
    """The archive is numpy's zip of .npy members, readable without this module."""
    path = _synthetic(2).save(tmp_path / "set.npz")
    with zipfile.ZipFile(path) as z:
        assert "version.npy" in z.namelist() and "mask_bits.npy" in z.namelist()
