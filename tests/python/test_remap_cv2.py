"""Our exported maps and our bilinear restoration against OpenCV's cv2.remap.

`mirrorview maps` must write float32 H×W C-order maps in OpenCV's convention (source pixel
centres at integers, invalid = -1), and `cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR)` on them
must reproduce `mirrorview restore --interp bilinear --map f32` within ±1 LSB on ≥ 99.9 % of valid
pixels (OpenCV 5 interpolates float maps with float weights, as our f32 path does; rounding of the
last bit differs). Our fixed-point path (`--map fixed`, 5 fractional bits) must likewise reproduce
cv2.remap on cv2.convertMaps(..., CV_16SC2) maps: ours round the f64 coordinate to 1/32 px,
OpenCV rounds the stored f32, which can land on the other side of a tie: hence ±1 rather than 0.
"""

import os
import subprocess

import cv2
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BIN = os.environ.get("MIRRORVIEW_BIN", os.path.join(ROOT, "target", "debug", "mirrorview"))


def make_image(w, h, seed):
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.float64)
    for s in (3, 9, 27):
        n = rng.standard_normal((h // s + 2, w // s + 2, 3))
        img += cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC) * 40
    yy, xx = np.mgrid[0:h, 0:w]
    img += (((xx // 20 + yy // 20) % 2) * 80 - 40)[..., None]
    return np.clip(img + 128, 0, 255).astype(np.uint8)


CASES = [
    ("paper-table1.toml", 640, 480, "panorama"),
    ("paper-table1.toml", 640, 480, "blindspot-left"),
    ("paper-table1.toml", 640, 480, "reverse"),
    ("hd-720p.toml", 1280, 720, "blindspot-right"),
]


@pytest.mark.parametrize("config,w,h,view", CASES)
def test_bilinear_matches_cv2_remap(tmp_path, config, w, h, view):
    cfg = os.path.join(ROOT, "deploy", config)
    img = make_image(w, h, seed=len(view))
    src = tmp_path / "src.png"
    cv2.imwrite(str(src), img)
    subprocess.run([BIN, "maps", "--config", cfg, "--view", view, "--out", str(tmp_path)], check=True)
    map_x = np.load(tmp_path / "map_x.npy")
    map_y = np.load(tmp_path / "map_y.npy")
    assert map_x.dtype == np.float32 and map_y.dtype == np.float32
    assert map_x.flags["C_CONTIGUOUS"] and map_x.shape == map_y.shape and map_x.ndim == 2
    assert np.isfinite(map_x).all() and np.isfinite(map_y).all()
    invalid = (map_x == -1) & (map_y == -1)
    valid = ~invalid
    assert valid.mean() > 0.2, "the view should mostly see the mirror"
    # Valid coordinates lie on the sensor (pixel centres at integers: [-0.5, w - 0.5]).
    assert map_x[valid].min() >= -0.5 and map_x[valid].max() <= w - 0.5
    assert map_y[valid].min() >= -0.5 and map_y[valid].max() <= h - 0.5

    m1, m2 = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)
    for kind, theirs in [
        ("f32", cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)),
        ("fixed", cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)),
    ]:
        out = tmp_path / f"ours-{kind}.png"
        subprocess.run(
            [BIN, "restore", "--config", cfg, "--view", view, "--input", str(src), "--output", str(out),
             "--interp", "bilinear", "--map", kind, "--fill", "0,0,0"],
            check=True,
        )
        ours = cv2.imread(str(out), cv2.IMREAD_COLOR)
        assert ours.shape == theirs.shape == (map_x.shape[0], map_x.shape[1], 3)
        diff = np.abs(ours.astype(np.int16) - theirs.astype(np.int16)).max(axis=2)
        within = (diff[valid] <= 1).mean()
        assert within >= 0.999, f"{view} {kind}: {within:.5f} of valid pixels within ±1 (max {diff[valid].max()})"
        # Invalid pixels are the fill colour in both.
        assert (ours[invalid] == 0).all() and (theirs[invalid] == 0).all()


def test_maps_file_is_plain_npy(tmp_path):
    cfg = os.path.join(ROOT, "deploy", "paper-table1.toml")
    subprocess.run([BIN, "maps", "--config", cfg, "--view", "reverse", "--out", str(tmp_path)], check=True)
    raw = (tmp_path / "map_x.npy").read_bytes()
    assert raw[:6] == b"\x93NUMPY"
    m = np.load(tmp_path / "map_x.npy")
    assert m.shape == (400, 400)
