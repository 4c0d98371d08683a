"""Training data for SURE: a photo pool from Debian packages, homography pairs, HPatches sequences.

The pool is built only from the Debian packages in `PACKAGES` (see DESIGN.md, "Data"): each
`.deb` is fetched with `apt-get download` into a cache folder and its image files are unpacked
with `dpkg-deb --fsys-tarfile | tar -x`. Every image is then screened (`screen_image`) so that
only real photographs and rich textures stay: big enough, not mostly transparent, not a normal
or specular map, with a wide gray-level histogram and enough gradient texture. One wallpaper
shipped at several sizes is kept once (64-bit DCT perceptual hash, Hamming distance <= 6; the
largest copy wins). The split into train/val is by source image, deterministic (a hash of the
kept image's perceptual hash), so that a val image never feeds training.

Pairs (`PairSampler`) are cut from one pool image: image A is a random axis-aligned crop at a
random scale, and B is the same scene seen through a random homography `H_ab` (A pixel -> B
pixel) built from rotation, scale, perspective and translation, with a `strength` knob in
[0, 1]. Both images then get independent photometric changes (brightness, contrast, gamma,
Gaussian blur, Gaussian noise). B is sampled from the source image itself, so it shows real
content where A's crop ends.

`write_hpatches` writes sequences in the HPatches layout: a folder per sequence with
`1.png` .. `6.png` and `H_1_2` .. `H_1_6` (3x3, text), where `H_1_k` maps pixel
coordinates of image 1 to image k; difficulty grows with k.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import cv2
import numpy as np

PACKAGES = (
    "mate-backgrounds",
    "gnome-backgrounds",
    "lomiri-wallpapers-16.04",
    "stellarium-data",
    "flightgear-data-base",
    "supertuxkart-data",
    "gimp-data",
)
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".webp", ".ppm", ".pat")
# Names that mark non-photographic maps in game and simulator textures.
REJECT_NAME_PARTS = (
    "normal", "_nm.", "_nm_", "_n.", "-n.", "_norm", "bump", "_spec", "-spec", "specular",
    "gloss", "_mask", "-mask", "mask.", "alpha", "height", "_disp", "lightmap", "_ao.", "icon",
    "logo", "splash", "font", "cursor", "button", "thumb", "preview", "screenshot", "gui/",
    "/icons/", "/ui/", "/fonts/", "/hud", "/cockpit", "instrument", "/aircraft/", "/docs/",
    "/doc/", "/signs/", "/symbols/", "/skycultures/", "/nebulae/", "/themes/", "/gui/",
    "/textures/sky/", "/planets/", "livery", "liveries", "interior",
)


# --------------------------------------------------------------------------------------------
# Fetching and unpacking.


def run(cmd: Sequence[str], cwd: Optional[Path] = None) -> None:
    res = subprocess.run(list(cmd), cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({res.returncode}): {res.stderr.strip()[-2000:]}")


def package_size(pkg: str) -> int:
    """Download size in bytes from `apt-cache show` (0 when unknown)."""
    res = subprocess.run(["apt-cache", "show", pkg], capture_output=True, text=True)
    for line in res.stdout.splitlines():
        if line.startswith("Size:"):
            return int(line.split()[1])
    return 0


def fetch_deb(pkg: str, cache: Path) -> Path:
    """The cached `.deb` of `pkg`, downloaded with `apt-get download` when missing."""
    cache.mkdir(parents=True, exist_ok=True)
    found = sorted(cache.glob(f"{pkg}_*.deb"))
    if not found:
        run(["apt-get", "download", pkg], cwd=cache)
        found = sorted(cache.glob(f"{pkg}_*.deb"))
    if not found:
        raise RuntimeError(f"apt-get download {pkg} produced no .deb in {cache}")
    return found[-1]


def unpack_images(deb: Path, dest: Path) -> List[Path]:
    """Unpacks the image files of `deb` into `dest` (once; a stamp file marks completion)."""
    stamp = dest / ".unpacked"
    if not stamp.exists():
        dest.mkdir(parents=True, exist_ok=True)
        pats = []
        for e in IMAGE_EXTS:
            pats += [f"*{e}", f"*{e.upper()}"]
        cmd = (f"dpkg-deb --fsys-tarfile '{deb}' | tar -x -C '{dest}' --wildcards "
               + " ".join(f"'{p}'" for p in pats))
        res = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True)
        # tar exits 2 when a wildcard matches nothing; that is not an error here.
        if res.returncode not in (0, 2):
            raise RuntimeError(f"unpacking {deb} failed: {res.stderr.strip()[-2000:]}")
        stamp.write_text(deb.name + "\n")
    return sorted(p for p in dest.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_EXTS)


# --------------------------------------------------------------------------------------------
# Reading and screening.


def read_gimp_pat(path: Path) -> Optional[np.ndarray]:
    """Reads a GIMP `.pat` pattern (big-endian header, then raw 8-bit pixels)."""
    b = path.read_bytes()
    if len(b) < 24 or b[20:24] != b"GPAT":
        return None
    header, _version, w, h, bpp = np.frombuffer(b[:20], dtype=">u4")
    pix = np.frombuffer(b[header:header + w * h * bpp], dtype=np.uint8)
    if pix.size != w * h * bpp:
        return None
    img = pix.reshape(h, w, bpp)
    if bpp == 1:
        return img[:, :, 0]
    if bpp == 2:
        return np.dstack([img[:, :, 0]] * 3 + [img[:, :, 1]])
    if bpp == 3:
        return img[:, :, ::-1].copy()
    return img[:, :, [2, 1, 0, 3]].copy()


def read_image(path: Path) -> Optional[np.ndarray]:
    """BGR, BGRA or gray uint8 image, or None when it cannot be decoded."""
    if path.suffix.lower() == ".pat":
        return read_gimp_pat(path)
    data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        return None
    if img.dtype == np.uint16:
        img = (img / 257).astype(np.uint8)
    if img.dtype != np.uint8:
        return None
    return img


def opaque_crop(img: np.ndarray) -> Tuple[Optional[np.ndarray], float]:
    """Drops the alpha channel; returns the largest run of fully opaque rows (stellarium's
    landscape panoramas have a transparent sky) and the transparent fraction of the input."""
    if img.ndim == 2 or img.shape[2] != 4:
        return img, 0.0
    alpha = img[:, :, 3]
    transparent = float((alpha < 250).mean())
    rows = (alpha >= 250).mean(axis=1) >= 0.999
    best, start, best_rng = 0, None, None
    for r, ok in enumerate(list(rows) + [False]):
        if ok and start is None:
            start = r
        elif not ok and start is not None:
            if r - start > best:
                best, best_rng = r - start, (start, r)
            start = None
    if best_rng is None:
        return None, transparent
    return img[best_rng[0]:best_rng[1], :, :3], transparent


def to_gray(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img
    if img.shape[2] == 4:
        img = img[:, :, :3]
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def phash(gray: np.ndarray) -> int:
    """64-bit DCT perceptual hash: signs of the 8x8 low frequencies against their median."""
    small = cv2.resize(gray, (32, 32), interpolation=cv2.INTER_AREA).astype(np.float32)
    low = cv2.dct(small)[:8, :8].flatten()
    bits = low > np.median(low[1:])
    return int("".join("1" if b else "0" for b in bits), 2)


def hamming(a: int, b: int) -> int:
    return bin(a ^ b).count("1")


@dataclass
class ScreenParams:
    min_side: int = 200  # both sides at least this (after the opaque crop)
    min_pixels: int = 200 * 256
    work_side: int = 1280  # texture statistics at this longest side (the pool's resolution)
    max_transparent: float = 0.5
    min_entropy: float = 5.0  # bits, gray-level histogram
    min_texture: float = 0.15  # fraction of pixels whose gradient magnitude exceeds 8/255 * 4
    max_flat: float = 0.3  # fraction of 8x8 blocks with std < 2 gray levels (UV atlases, logos)
    max_normal_map: float = 0.8  # fraction of pixels that look like a tangent-space normal map
    min_colours: int = 64  # distinct (quantised, 5 bits per channel) colours: palette graphics


def screen_image(img: np.ndarray, rel_path: str, p: ScreenParams = ScreenParams()
                 ) -> Tuple[Optional[np.ndarray], str, Dict[str, float]]:
    """Returns (gray image or None, reason, statistics). The reason is "ok" when kept."""
    stats: Dict[str, float] = {}
    low = rel_path.lower()
    for part in REJECT_NAME_PARTS:
        if part in low:
            return None, f"name:{part.strip('/_.-')}", stats
    img, transparent = opaque_crop(img)
    stats["transparent"] = round(transparent, 3)
    if img is None or transparent > p.max_transparent and img.shape[0] < p.min_side:
        return None, "transparent", stats
    h, w = img.shape[:2]
    stats["w"], stats["h"] = w, h
    if min(h, w) < p.min_side or h * w < p.min_pixels:
        return None, "small", stats
    if max(h, w) > p.work_side:
        s = p.work_side / max(h, w)
        img = cv2.resize(img, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
    if img.ndim == 3:
        b, g, r = [img[:, :, i].astype(np.int16) for i in range(3)]
        # Tangent-space normal maps: blue high, red and green around the middle.
        nm = (b > 180) & (np.abs(r - 128) < 70) & (np.abs(g - 128) < 70)
        stats["normal_map"] = round(float(nm.mean()), 3)
        if stats["normal_map"] > p.max_normal_map and abs(float(r.mean()) - 128) < 25 \
                and abs(float(g.mean()) - 128) < 25:
            return None, "normal_map", stats
        q = (img[::2, ::2] >> 3).astype(np.int32)
        ncol = len(np.unique(q[:, :, 0] * 1024 + q[:, :, 1] * 32 + q[:, :, 2]))
        stats["colours"] = ncol
        if ncol < p.min_colours:
            return None, "few_colours", stats
    gray = to_gray(img)
    hist = np.bincount(gray.ravel(), minlength=256).astype(np.float64)
    hist /= hist.sum()
    ent = float(-(hist[hist > 0] * np.log2(hist[hist > 0])).sum())
    stats["entropy"] = round(ent, 2)
    if ent < p.min_entropy:
        return None, "low_entropy", stats
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy)
    tex = float((mag > 32.0).mean())
    stats["texture"] = round(tex, 3)
    if tex < p.min_texture:
        return None, "low_texture", stats
    hb, wb = h // 8 * 8, w // 8 * 8
    blocks = g[:hb, :wb].reshape(hb // 8, 8, wb // 8, 8).std(axis=(1, 3))
    flat = float((blocks < 2.0).mean())
    stats["flat"] = round(flat, 3)
    if flat > p.max_flat:
        return None, "flat", stats
    return gray, "ok", stats


def split_of(ph: int, val_percent: int = 10) -> str:
    """Deterministic split from the perceptual hash (so all copies of one image agree)."""
    d = hashlib.sha256(f"{ph:016x}".encode()).digest()
    return "val" if d[0] * 100 // 256 < val_percent else "train"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_pool(root: Path, packages: Iterable[str] = PACKAGES, max_side: int = 1280,
               val_percent: int = 10, params: ScreenParams = ScreenParams(),
               log=print) -> dict:
    """Fetches, unpacks, screens, dedupes and writes the gray pool under `root/pool/{split}`.

    Returns the manifest (also written by the caller): per package kept/rejected counts with
    reasons, and for every kept image its package, path, source size and sha256, pool file,
    pool size and sha256, split and perceptual hash.
    """
    cache, raw, pool = root / "cache", root / "cache" / "unpacked", root / "pool"
    candidates = []  # (pkg, rel, src_path, gray, ph, stats)
    per_pkg: Dict[str, dict] = {}
    for pkg in packages:
        deb = fetch_deb(pkg, cache)
        files = unpack_images(deb, raw / pkg)
        info = {"deb": deb.name, "deb_size": deb.stat().st_size, "deb_sha256": sha256_file(deb),
                "images": len(files), "kept": 0, "rejected": {},
                "rejected_files": []}
        per_pkg[pkg] = info
        log(f"{pkg}: {len(files)} image files")
        for f in files:
            rel = str(f.relative_to(raw / pkg))
            img = read_image(f)
            if img is None:
                info["rejected"]["undecodable"] = info["rejected"].get("undecodable", 0) + 1
                info["rejected_files"].append([rel, "undecodable"])
                continue
            gray, reason, stats = screen_image(img, rel, params)
            if gray is None:
                key = reason.split(":")[0]
                info["rejected"][key] = info["rejected"].get(key, 0) + 1
                info["rejected_files"].append([rel, reason])
                continue
            candidates.append((pkg, rel, f, gray, phash(gray), stats))
    # Dedupe: the largest copy of each perceptual-hash cluster wins.
    candidates.sort(key=lambda c: -c[3].size)
    kept: List[tuple] = []
    for c in candidates:
        if any(hamming(c[4], k[4]) <= 6 for k in kept):
            info = per_pkg[c[0]]
            info["rejected"]["duplicate"] = info["rejected"].get("duplicate", 0) + 1
            info["rejected_files"].append([c[1], "duplicate"])
            continue
        kept.append(c)
    entries = []
    for split in ("train", "val"):
        (pool / split).mkdir(parents=True, exist_ok=True)
    for pkg, rel, src, gray, ph, stats in sorted(kept, key=lambda c: (c[0], c[1])):
        h, w = gray.shape
        s = min(1.0, max_side / max(h, w))
        if s < 1.0:
            gray = cv2.resize(gray, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
        split = split_of(ph, val_percent)
        name = (pkg + "__" + rel.replace("/", "__")).rsplit(".", 1)[0] + ".png"
        out = pool / split / name
        cv2.imwrite(str(out), gray)
        per_pkg[pkg]["kept"] += 1
        entries.append({
            "package": pkg, "path": rel, "size": src.stat().st_size, "sha256": sha256_file(src),
            "pool_file": f"{split}/{name}", "pool_size": out.stat().st_size,
            "pool_sha256": sha256_file(out), "pool_wh": [gray.shape[1], gray.shape[0]],
            "split": split, "phash": f"{ph:016x}", "stats": stats,
        })
    # Remove stale pool files of earlier runs.
    names = {e["pool_file"] for e in entries}
    for split in ("train", "val"):
        for f in (pool / split).glob("*.png"):
            if f"{split}/{f.name}" not in names:
                f.unlink()
    counts = {s: sum(e["split"] == s for e in entries) for s in ("train", "val")}
    return {"format": "sure-pool-v1", "max_side": max_side, "val_percent": val_percent,
            "screen": dataclasses.asdict(params), "packages": per_pkg, "counts": counts,
            "images": entries}


def pool_files(root: Path, split: str) -> List[Path]:
    files = sorted((root / "pool" / split).glob("*.png"))
    if not files:
        raise FileNotFoundError(f"no pool images in {root / 'pool' / split}; run tools/data.py build")
    return files


# --------------------------------------------------------------------------------------------
# Homographies and photometric changes.


def random_homography(w: int, h: int, strength: float, rng: np.random.Generator) -> np.ndarray:
    """A random homography of a w x h frame about its centre, A pixel -> B pixel.

    At strength 1: rotation up to +-30 degrees, scale in [1/1.6, 1.6], corner perturbation of
    up to 15 % of the frame (perspective), translation up to 15 % of the frame.
    Pixel coordinates are those of cv2 (pixel centres at integers).
    """
    s = float(np.clip(strength, 0.0, 1.0))
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    ang = math.radians(rng.uniform(-30.0, 30.0) * s)
    scale = math.exp(rng.uniform(-1.0, 1.0) * math.log(1.6) * s)
    c, sn = math.cos(ang) * scale, math.sin(ang) * scale
    rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    src = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * [w / 2, h / 2]
    dst = src + rng.uniform(-1.0, 1.0, size=(4, 2)) * 0.15 * s * [w, h] * 0.5
    persp = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    t = rng.uniform(-1.0, 1.0, size=2) * 0.15 * s * [w, h]
    to_c = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    back = np.array([[1, 0, cx + t[0]], [0, 1, cy + t[1]], [0, 0, 1.0]])
    hm = back @ rot @ persp @ to_c
    return hm / hm[2, 2]


def warp_points(hm: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ hm.T
    return p[:, :2] / p[:, 2:3]


def photometric(img: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, gamma, Gaussian blur and noise on a uint8 gray image."""
    s = float(np.clip(strength, 0.0, 1.0))
    x = img.astype(np.float32) / 255.0
    gamma = math.exp(rng.uniform(-1, 1) * math.log(1.8) * s)
    x = np.power(np.clip(x, 0, 1), gamma)
    contrast = math.exp(rng.uniform(-1, 1) * math.log(1.6) * s)
    bright = rng.uniform(-0.2, 0.2) * s
    x = (x - 0.5) * contrast + 0.5 + bright
    if rng.uniform() < 0.5 * s + 0.1:
        sigma = rng.uniform(0.3, 0.3 + 1.5 * s)
        x = cv2.GaussianBlur(x, (0, 0), sigma)
    noise = rng.uniform(0, 0.03 * s)
    if noise > 0:
        x = x + rng.normal(0, noise, size=x.shape).astype(np.float32)
    return (np.clip(x, 0, 1) * 255.0 + 0.5).astype(np.uint8)


def load_gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(f"cannot read {path}")
    return img


@dataclass
class Pair:
    a: np.ndarray  # (h, w) uint8
    b: np.ndarray  # (h, w) uint8
    h_ab: np.ndarray  # (3, 3) float64, A pixel -> B pixel


def sample_pair(src: np.ndarray, w: int, h: int, strength: float, rng: np.random.Generator,
                photo_strength: Optional[float] = None, min_overlap: float = 0.35,
                tries: int = 20) -> Pair:
    """Cuts a (w x h) pair out of the gray image `src` (see the module doc)."""
    photo = strength if photo_strength is None else photo_strength
    sh, sw = src.shape
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
    st = strength
    for attempt in range(tries):
        # Crop of the source, at a scale between "native" and "whole image fits".
        max_k = min(sw / w, sh / h)
        if max_k < 1.0:
            k = max_k * 0.999  # upsample small sources
        else:
            k = math.exp(rng.uniform(0.0, math.log(max(1.0, max_k * 0.8)) + 1e-9))
        cw, ch = w * k, h * k
        x0 = rng.uniform(0, max(0.0, sw - cw))
        y0 = rng.uniform(0, max(0.0, sh - ch))
        m_a = np.array([[k, 0, x0 + (k - 1) / 2], [0, k, y0 + (k - 1) / 2], [0, 0, 1.0]])  # A->src
        h_ab = random_homography(w, h, st, rng)
        m_b = m_a @ np.linalg.inv(h_ab)  # B pixel -> src pixel
        b_in_src = warp_points(m_b, corners)
        inside = (b_in_src[:, 0].min() >= -0.5 and b_in_src[:, 1].min() >= -0.5
                  and b_in_src[:, 0].max() <= sw - 0.5 and b_in_src[:, 1].max() <= sh - 0.5)
        # Overlap: fraction of A's grid that lands inside B.
        gx, gy = np.meshgrid(np.linspace(0, w - 1, 16), np.linspace(0, h - 1, 12))
        q = warp_points(h_ab, np.stack([gx.ravel(), gy.ravel()], 1))
        overlap = float(((q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0)
                         & (q[:, 1] <= h - 1)).mean())
        if inside and overlap >= min_overlap:
            break
        if attempt % 4 == 3:
            st *= 0.7
    # Anti-aliasing: blur the source by the downscale factor before sampling.
    base = src
    if k > 1.5:
        base = cv2.GaussianBlur(src, (0, 0), 0.5 * math.sqrt(k * k - 1))
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    a = cv2.warpPerspective(base, m_a, (w, h), flags=flags, borderMode=cv2.BORDER_REFLECT)
    b = cv2.warpPerspective(base, m_b, (w, h), flags=flags, borderMode=cv2.BORDER_REFLECT)
    return Pair(photometric(a, photo, rng), photometric(b, photo, rng), h_ab)


class PairSampler:
    """Endless random pairs from a list of pool images (images cached in memory)."""

    def __init__(self, files: Sequence[Path], w: int, h: int, strength: float = 0.6,
                 seed: int = 0, cache_images: bool = True):
        if not files:
            raise ValueError("PairSampler needs at least one image")
        self.files, self.w, self.h, self.strength = list(files), w, h, strength
        self.rng = np.random.default_rng(seed)
        self.cache: Dict[int, np.ndarray] = {}
        self.cache_images = cache_images

    def image(self, i: int) -> np.ndarray:
        if i in self.cache:
            return self.cache[i]
        img = load_gray(self.files[i])
        if self.cache_images:
            self.cache[i] = img
        return img

    def sample(self) -> Pair:
        i = int(self.rng.integers(len(self.files)))
        return sample_pair(self.image(i), self.w, self.h, self.strength, self.rng)

    def batch(self, n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, h, w) uint8 A, (n, h, w) uint8 B, (n, 3, 3) float64 H_ab."""
        ps = [self.sample() for _ in range(n)]
        return (np.stack([p.a for p in ps]), np.stack([p.b for p in ps]),
                np.stack([p.h_ab for p in ps]))


# --------------------------------------------------------------------------------------------
# HPatches-format sequences.


def write_hpatches(files: Sequence[Path], out: Path, n_seq: int, w: int, h: int,
                   seed: int = 1234, strengths: Sequence[float] = (0.3, 0.45, 0.6, 0.75, 0.9),
                   ext: str = "png") -> List[Path]:
    """Writes `n_seq` sequences (one per source image, cycling if needed) under `out`.

    Image 1 is a crop of the source; image k (2..6) is the source seen through `H_1_k` with
    strength `strengths[k - 2]` and its own photometric change. Returns the sequence folders.
    """
    rng = np.random.default_rng(seed)
    out.mkdir(parents=True, exist_ok=True)
    seqs = []
    for s in range(n_seq):
        f = files[s % len(files)]
        src = load_gray(f)
        sh, sw = src.shape
        pkg, _, rest = f.stem.partition("__")
        seq = out / f"g_{s:03d}_{pkg.split('-')[0]}_{rest.rsplit('__', 1)[-1][:32]}"
        seq.mkdir(parents=True, exist_ok=True)
        k = min(sw / w, sh / h) * rng.uniform(0.6, 0.9)
        k = max(k, 1e-3)
        cw, ch = w * k, h * k
        x0 = rng.uniform(0, max(0.0, sw - cw))
        y0 = rng.uniform(0, max(0.0, sh - ch))
        m_a = np.array([[k, 0, x0 + (k - 1) / 2], [0, k, y0 + (k - 1) / 2], [0, 0, 1.0]])
        base = cv2.GaussianBlur(src, (0, 0), 0.5 * math.sqrt(k * k - 1)) if k > 1.5 else src
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        img1 = cv2.warpPerspective(base, m_a, (w, h), flags=flags, borderMode=cv2.BORDER_REFLECT)
        cv2.imwrite(str(seq / f"1.{ext}"), img1)
        corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
        for idx, st in enumerate(strengths, start=2):
            for attempt in range(50):
                hm = random_homography(w, h, st * (0.97 ** attempt), rng)
                m_b = m_a @ np.linalg.inv(hm)
                c = warp_points(m_b, corners)
                if (c[:, 0].min() >= -0.5 and c[:, 1].min() >= -0.5
                        and c[:, 0].max() <= sw - 0.5 and c[:, 1].max() <= sh - 0.5):
                    break
            img = cv2.warpPerspective(base, m_b, (w, h), flags=flags,
                                      borderMode=cv2.BORDER_REFLECT)
            cv2.imwrite(str(seq / f"{idx}.{ext}"), photometric(img, st, rng))
            np.savetxt(seq / f"H_1_{idx}", hm, fmt="%.10e")
        (seq / "SOURCE").write_text(f"{f.name}\nseed {seed} sequence {s} size {w}x{h}\n")
        seqs.append(seq)
    return seqs


def read_hpatches_seq(seq: Path) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """Images 1..6 (gray uint8) and homographies H_1_2..H_1_6 of one HPatches sequence."""
    imgs = []
    for i in range(1, 7):
        cand = [p for p in seq.glob(f"{i}.*") if p.suffix.lower() in (".png", ".ppm", ".jpg")]
        if not cand:
            raise FileNotFoundError(f"{seq}: image {i} missing")
        imgs.append(load_gray(cand[0]))
    hs = [np.loadtxt(seq / f"H_1_{i}") for i in range(2, 7)]
    return imgs, hs
