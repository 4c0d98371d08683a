"""Data pool screening, pair sampling and HPatches writing (no network: a hand-built .deb)."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sure_ref import data as D  # noqa: E402


def texture(h, w, seed=0, colour=False):
    """A photo-like random texture: noise blurred at several scales."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s in (1, 3, 9, 27):
        img += cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), s) * s ** 0.5
    img = (img - img.min()) / (img.max() - img.min()) * 255
    g = img.astype(np.uint8)
    if colour:
        return np.dstack([g, np.roll(g, 7, 0), np.roll(g, 13, 1)])
    return g


def ncc(a, b):
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def test_identity_at_zero_strength():
    rng = np.random.default_rng(0)
    assert np.allclose(D.random_homography(320, 240, 0.0, rng), np.eye(3), atol=1e-12)


def test_sample_pair_homography_is_consistent():
    src = texture(600, 800, seed=1)
    rng = np.random.default_rng(3)
    for _ in range(5):
        p = D.sample_pair(src, 160, 120, 0.8, rng, photo_strength=0.0)
        assert p.a.shape == (120, 160) and p.b.shape == (120, 160) and p.a.dtype == np.uint8
        # Warp A into B's frame with H_ab; where A is defined, it must equal B.
        a_in_b = cv2.warpPerspective(p.a.astype(np.float32), p.h_ab, (160, 120), flags=cv2.INTER_LINEAR,
                                     borderValue=-1)
        mask = cv2.warpPerspective(np.ones((120, 160), np.float32), p.h_ab, (160, 120)) > 0.999
        mask = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert mask.mean() > 0.2
        diff = np.abs(a_in_b[mask] - p.b.astype(np.float32)[mask])
        assert diff.mean() < 6.0, diff.mean()
        # A wrong homography does much worse.
        wrong = p.h_ab @ np.array([[1, 0, 4.0], [0, 1, 0], [0, 0, 1]])
        bad = cv2.warpPerspective(p.a.astype(np.float32), wrong, (160, 120))
        assert np.abs(bad[mask] - p.b.astype(np.float32)[mask]).mean() > 2 * diff.mean()


def test_photometric_changes_but_keeps_structure():
    img = texture(120, 160, seed=2)
    out = D.photometric(img, 1.0, np.random.default_rng(5))
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert not np.array_equal(out, img)
    assert ncc(out.astype(np.float64), img.astype(np.float64)) > 0.7
    same = D.photometric(img, 0.0, np.random.default_rng(5))
    assert np.abs(same.astype(int) - img).max() <= 1 or ncc(same * 1.0, img * 1.0) > 0.99


def test_screen_rejects_flat_small_named_and_normal_maps():
    ok, reason, _ = D.screen_image(texture(400, 500, colour=True), "textures/rock.png")
    assert reason == "ok" and ok.ndim == 2
    flat = np.full((400, 500), 128, np.uint8)
    flat[100:200, 100:200] = 30  # a logo-like shape
    assert D.screen_image(flat, "a.png")[1] in ("low_entropy", "low_texture", "flat")
    assert D.screen_image(texture(100, 100), "a.png")[1] == "small"
    assert D.screen_image(texture(400, 500), "icons/hicolor/a.png")[1].startswith("name:")
    assert D.screen_image(texture(400, 500), "textures/rock_nm.png")[1].startswith("name:")
    t = texture(400, 500)
    nm = np.dstack([np.full_like(t, 250), 96 + t // 4, 96 + np.roll(t, 5, 1) // 4])  # BGR
    assert D.screen_image(nm, "textures/rock.png")[1] == "normal_map"
    rgba = np.dstack([texture(400, 500, colour=True), np.zeros((400, 500), np.uint8)])
    rgba[:300, :, 3] = 255  # opaque rows 0..299: the crop is kept
    g, reason, st = D.screen_image(rgba, "landscape.png")
    assert reason == "ok" and g.shape == (300, 500)


def test_phash_finds_resized_copies():
    a = texture(480, 640, seed=4)
    a_small = cv2.resize(a, (320, 240), interpolation=cv2.INTER_AREA)
    b = texture(480, 640, seed=5)
    assert D.hamming(D.phash(a), D.phash(a_small)) <= 6
    assert D.hamming(D.phash(a), D.phash(b)) > 12


def test_gimp_pattern_reader(tmp_path):
    w, h = 4, 3
    name = b"test\0"
    header = 24 + len(name)
    pix = np.arange(w * h * 3, dtype=np.uint8)
    blob = (np.array([header, 1, w, h, 3], dtype=">u4").tobytes() + b"GPAT" + name + pix.tobytes())
    f = tmp_path / "t.pat"
    f.write_bytes(blob)
    img = D.read_image(f)
    assert img.shape == (h, w, 3)
    assert np.array_equal(img[:, :, ::-1].reshape(-1), pix)  # stored RGB, returned BGR


def make_deb(tmp_path, name, files):
    root = tmp_path / "debroot"
    (root / "DEBIAN").mkdir(parents=True)
    (root / "DEBIAN" / "control").write_text(
        f"Package: {name}\nVersion: 1.0\nArchitecture: all\nMaintainer: t <t@t>\nDescription: t\n")
    for rel, img in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), img)
    (tmp_path / "data" / "cache").mkdir(parents=True)
    deb = tmp_path / "data" / "cache" / f"{name}_1.0_all.deb"
    subprocess.run(["dpkg-deb", "-b", "--root-owner-group", str(root), str(deb)], check=True,
                   capture_output=True)
    return deb


@pytest.mark.skipif(subprocess.run(["which", "dpkg-deb"], capture_output=True).returncode != 0,
                    reason="dpkg-deb not installed")
def test_build_pool_from_deb(tmp_path):
    photo = texture(700, 900, seed=7, colour=True)
    files = {
        "usr/share/backgrounds/photo.jpg": photo,
        "usr/share/backgrounds/photo-small.png": cv2.resize(photo, (450, 350)),  # duplicate
        "usr/share/backgrounds/other.png": texture(500, 600, seed=8, colour=True),
        "usr/share/backgrounds/flat.png": np.full((500, 600, 3), 80, np.uint8),
        "usr/share/icons/x.png": texture(300, 300, seed=9),
    }
    for i in range(12):
        files[f"usr/share/textures/t{i}.png"] = texture(320, 400, seed=20 + i, colour=True)
    make_deb(tmp_path, "fake-photos", files)
    root = tmp_path / "data"
    man = D.build_pool(root, ["fake-photos"], max_side=512, log=lambda *a: None)
    info = man["packages"]["fake-photos"]
    assert info["images"] == 17
    assert info["kept"] == 14
    assert info["rejected"] == {"duplicate": 1, "few_colours": 1, "name": 1}
    assert sorted(r[1] for r in info["rejected_files"]) == ["duplicate", "few_colours", "name:icon"]
    kept = {e["path"] for e in man["images"]}
    assert "usr/share/backgrounds/photo.jpg" in kept and "usr/share/backgrounds/photo-small.png" not in kept
    assert man["counts"]["train"] + man["counts"]["val"] == 14
    for e in man["images"]:
        out = root / "pool" / e["pool_file"]
        assert out.exists() and D.sha256_file(out) == e["pool_sha256"]
        assert max(cv2.imread(str(out), cv2.IMREAD_UNCHANGED).shape) <= 512
    # Re-running is deterministic (same split, same files).
    man2 = D.build_pool(root, ["fake-photos"], max_side=512, log=lambda *a: None)
    assert [e["pool_file"] for e in man2["images"]] == [e["pool_file"] for e in man["images"]]
    json.dumps(man)  # serialisable


def test_hpatches_round_trip(tmp_path):
    srcs = []
    for i in range(2):
        f = tmp_path / f"src{i}.png"
        cv2.imwrite(str(f), texture(700, 900, seed=30 + i))
        srcs.append(f)
    seqs = D.write_hpatches(srcs, tmp_path / "hp", 3, 320, 240, seed=1)
    assert len(seqs) == 3
    for s in seqs:
        names = sorted(p.name for p in s.iterdir())
        assert names == sorted(["1.png", "2.png", "3.png", "4.png", "5.png", "6.png", "H_1_2", "H_1_3",
                                "H_1_4", "H_1_5", "H_1_6", "SOURCE"])
        imgs, hs = D.read_hpatches_seq(s)
        assert all(im.shape == (240, 320) for im in imgs)
        for k, hm in enumerate(hs, start=2):
            assert hm.shape == (3, 3)
            warped = cv2.warpPerspective(imgs[0].astype(np.float32), hm, (320, 240))
            mask = cv2.warpPerspective(np.ones((240, 320), np.float32), hm, (320, 240)) > 0.999
            assert mask.mean() > 0.2
            assert ncc(warped[mask], imgs[k - 1].astype(np.float32)[mask]) > 0.6
