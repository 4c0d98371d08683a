"""tools/refine_ablation.py: the NumPy refinement recovers known warps, ignores gain and bias,
keeps the network's point where it must.

Run: tools/.venv/bin/python -m pytest tools/tests/test_refine_ablation.py (a second).
"""

import numpy as np

import refine_ablation as ra


def texture(x, y):
    return (128 + 40 * np.sin(0.31 * x + 0.11 * y) + 30 * np.cos(0.23 * y - 0.17 * x + 1)
            + 25 * np.sin(0.9 * x + 0.3 * y) * np.cos(0.7 * y - 0.2 * x) + 15 * np.sin(1.3 * y + 0.5))


def render(w, h, s=np.eye(2), t=(0.0, 0.0), gain=1.0, bias=0.0):
    """Content seen through q = c + s (x - c) + t, then gain and bias, rounded to 8 bits."""
    c = np.array([w / 2, h / 2])
    jj, ii = np.mgrid[0:h, 0:w]
    q = np.stack([ii + 0.5, jj + 0.5], -1) - c - np.asarray(t)
    x = q @ np.linalg.inv(s).T + c
    return np.clip(np.round(gain * texture(x[..., 0], x[..., 1]) + bias), 0, 255)


def grid(w, h, s, t):
    c = np.array([w / 2, h / 2])
    pa = np.array([[c[0] + dx, c[1] + dy] for dx in (-16, 0, 16) for dy in (-12, 0, 12)], float)
    truth = (pa - c) @ np.asarray(s).T + c + np.asarray(t)
    return pa, truth


def test_affine_recovers_rotation_and_scale_translation_does_not():
    w, h = 112, 96
    ang = 0.21
    s = 1.15 * np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    t = (1.3, -0.7)
    a, b = render(w, h), render(w, h, s, t)
    pa, truth = grid(w, h, s, t)
    guess = truth + [0.9, -1.1]
    pb, st = ra.refine(a, b, pa, guess, ra.Variant())
    assert (st == 0).all(), st
    e_aff = np.linalg.norm(pb - truth, axis=1).mean()
    pt, _ = ra.refine(a, b, pa, guess, ra.Variant(affine=False))
    e_tr = np.linalg.norm(pt - truth, axis=1).mean()
    assert e_aff < 0.05 and e_tr > 3 * e_aff, (e_aff, e_tr)


def test_gain_and_bias_do_not_move_the_point():
    w, h = 112, 96
    t = (1.37, -0.62)
    a, b = render(w, h), render(w, h, np.eye(2), t, gain=0.55, bias=70)
    pa, truth = grid(w, h, np.eye(2), t)
    guess = truth + [0.9, -1.1]
    for affine in (False, True):
        on, st = ra.refine(a, b, pa, guess, ra.Variant(affine=affine))
        off, _ = ra.refine(a, b, pa, guess, ra.Variant(affine=affine, gain_bias=False))
        e_on = np.linalg.norm(on - truth, axis=1).mean()
        e_off = np.linalg.norm(off - truth, axis=1).mean()
        assert (st == 0).all() and e_on < 0.05 and e_off > 3 * e_on, (affine, e_on, e_off)


def test_flat_border_and_far_keep_the_network_point():
    w, h = 64, 48
    tex, flat = render(w, h), np.full((h, w), 77.0)
    pa = np.array([[32.0, 24.0], [3.0, 24.0], [30.0, 24.0]])
    pb = np.array([[33.0, 24.0], [30.0, 24.0], [62.0, 24.0]])
    out, st = ra.refine(flat, tex, pa[:1], pb[:1], ra.Variant())
    assert st.tolist() == [1] and np.array_equal(out, pb[:1])
    out, st = ra.refine(tex, tex, pa[1:], pb[1:], ra.Variant())
    assert st.tolist() == [2, 2] and np.array_equal(out, pb[1:])
    moved = render(w, h, np.eye(2), (3.0, 0.0))
    out, st = ra.refine(tex, moved, pa[2:], np.array([[31.5, 24.0]]), ra.Variant(max_shift=1.0))
    assert st.tolist() == [3] and np.array_equal(out, [[31.5, 24.0]])
    out, st = ra.refine(tex, moved, pa[2:], np.array([[31.5, 24.0]]), ra.Variant())
    assert st.tolist() == [0] and abs(out[0, 0] - 33.0) < 0.05
    empty, st = ra.refine(tex, tex, np.zeros((0, 2)), np.zeros((0, 2)), ra.Variant())
    assert empty.shape == (0, 2) and st.shape == (0,)
