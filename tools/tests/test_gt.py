"""Ground truth from a known homography, checked on hand-made cases."""

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sure_ref.gt import grid_centres, homography_gt, warp  # noqa: E402


def translation(tx, ty):
    return torch.tensor([[[1.0, 0, tx], [0, 1.0, ty], [0, 0, 1.0]]], dtype=torch.float64)


def test_pure_translation_by_whole_cells():
    # Shift by 16 px right, 8 px down on a 64x48 frame (grid 6 x 8): A cell (r, c) -> (r+1, c+2).
    gt = homography_gt(translation(16, 8), (48, 64), (48, 64))
    w8 = 8
    for b, i, j in zip(gt.b.tolist(), gt.i.tolist(), gt.j.tolist()):
        r, c = divmod(i, w8)
        assert j == (r + 1) * w8 + (c + 2)
    # Every A cell whose image lies inside B matches: rows 0..4, cols 0..5.
    assert gt.i.numel() == 5 * 6
    assert set(gt.i.tolist()) == {r * w8 + c for r in range(5) for c in range(6)}
    assert torch.allclose(gt.fine, torch.zeros_like(gt.fine), atol=1e-6)
    assert gt.conf.sum() == 30 and gt.conf.shape == (1, 48, 48)


def test_sub_cell_translation_gives_fine_offset():
    # 3 px right and 2 px up: each centre lands 3/8 right, 2/8 up of the same cell's centre.
    gt = homography_gt(translation(3, -2), (32, 32), (32, 32))
    # Row 0 stays inside B (y = 4 - 2 = 2 >= 0), so all 16 cells match.
    assert gt.i.numel() == 16
    assert torch.equal(gt.i, gt.j)
    expect = torch.tensor([3 / 8, -2 / 8]).expand(16, 2)
    assert torch.allclose(gt.fine, expect, atol=1e-6)
    assert (gt.fine.abs() <= 0.5).all()


def test_offset_past_half_cell_moves_to_next_cell():
    # 6 px right: centre 4 -> 10, in cell 1, offset (10 - 12) / 8 = -0.25.
    gt = homography_gt(translation(6, 0), (16, 32), (16, 32))
    w8 = 4
    rc = [(i // w8, i % w8, j // w8, j % w8) for i, j in zip(gt.i.tolist(), gt.j.tolist())]
    assert all(r == rb and cb == c + 1 for r, c, rb, cb in rc)
    assert gt.i.numel() == 2 * 3  # the last column goes out of B
    assert torch.allclose(gt.fine[:, 0], torch.full((6,), -0.25))


def test_offset_convention_matters():
    # With offset 0.5 (OpenCV H), a scale by 2 about the OpenCV origin maps model point p to
    # 2 (p - 0.5) + 0.5 = 2p - 0.5. Cell 0 centre (4, 4) -> (7.5, 7.5): B cell 0, offset 3.5/8.
    s = torch.tensor([[[2.0, 0, 0], [0, 2.0, 0], [0, 0, 1]]], dtype=torch.float64)
    q = warp(s, torch.tensor([[4.0, 4.0]]), offset=0.5)
    assert torch.allclose(q, torch.tensor([[[7.5, 7.5]]], dtype=torch.float64))
    q0 = warp(s, torch.tensor([[4.0, 4.0]]), offset=0.0)
    assert torch.allclose(q0, torch.tensor([[[8.0, 8.0]]], dtype=torch.float64))
    gt = homography_gt(s, (32, 32), (32, 32), offset=0.5)
    # A cell 0 -> q = (7.5, 7.5) in B cell 0; B cell 0 centre back: (4 - .5)/2 + .5 = 2.25 in A cell 0.
    k = (gt.i == 0).nonzero()
    assert k.numel() == 1 and gt.j[k].item() == 0
    assert torch.allclose(gt.fine[k.item()], torch.tensor([3.5 / 8, 3.5 / 8]))


def test_mutual_check_drops_many_to_one():
    # Scale by 0.5: two A cells fall into one B cell; only the one the B centre maps back to stays.
    s = torch.tensor([[[0.5, 0, 0], [0, 0.5, 0], [0, 0, 1]]], dtype=torch.float64)
    gt = homography_gt(s, (64, 64), (64, 64), offset=0.0)
    assert gt.i.numel() > 0
    # Each B cell appears at most once.
    assert len(set(gt.j.tolist())) == gt.j.numel()
    # The mutual partner: B cell centre / 0.5 lies in the A cell.
    cb = grid_centres(8, 8)[gt.j]
    back = cb * 2.0
    assert torch.equal(torch.floor(back[:, 0] / 8).long() + 8 * torch.floor(back[:, 1] / 8).long(), gt.i)
    # At scale 0.5 the mutual pairs are A cells (2m + 1, 2n + 1) -> B (m, n): 16 of them.
    assert gt.i.numel() == 16


def test_random_homography_consistent_with_points_and_batch():
    rng = np.random.default_rng(0)
    hs = []
    for _ in range(3):
        h = np.eye(3) + rng.normal(0, [[0.05, 0.05, 3], [0.05, 0.05, 3], [1e-4, 1e-4, 0]])
        hs.append(h)
    hm = torch.tensor(np.stack(hs))
    gt = homography_gt(hm, (48, 64), (48, 64))
    assert gt.b.numel() > 0 and sorted(set(gt.b.tolist())) == [0, 1, 2]
    # pts_b is the exact image and equals the B cell centre + 8 * fine.
    cb = grid_centres(6, 8)[gt.j].float()
    assert torch.allclose(cb + 8 * gt.fine, gt.pts_b, atol=1e-4)
    assert (gt.fine >= -0.5).all() and (gt.fine < 0.5).all()
    for b in range(3):
        sel = gt.b == b
        p = gt.pts_a[sel].double().numpy() - 0.5
        q = np.concatenate([p, np.ones((len(p), 1))], 1) @ hs[b].T
        q = q[:, :2] / q[:, 2:] + 0.5
        assert np.allclose(q, gt.pts_b[sel].numpy(), atol=1e-3)


def test_bad_sizes_raise():
    import pytest

    with pytest.raises(ValueError):
        homography_gt(translation(0, 0), (30, 32), (32, 32))
    with pytest.raises(ValueError):
        homography_gt(torch.eye(3), (32, 32), (32, 32))


def test_match_targets_of_wrong_matches_leave_the_cell():
    from sure_ref.gt import match_targets
    # identity homography on a 64x48 pair (grid 8x6): the right match of cell i is cell i
    hm = torch.eye(3, dtype=torch.float64)[None]
    b = torch.tensor([0, 0, 0])
    i = torch.tensor([9, 9, 9])
    j = torch.tensor([9, 10, 9 + 2 * 8])  # right, one cell right, two cells down
    y, ok = match_targets(hm, b, i, j, (48, 64), (48, 64))
    assert ok.all()
    assert torch.allclose(y, torch.tensor([[0.0, 0.0], [-1.0, 0.0], [0.0, -2.0]]), atol=1e-6)
    # clipping
    y, _ = match_targets(hm, b[:1], torch.tensor([0]), torch.tensor([47]), (48, 64), (48, 64), clip=3.0)
    assert torch.allclose(y, torch.tensor([[-3.0, -3.0]]))
