//! Motion consistency: how far each match's displacement lies from the affine motion of its
//! neighbours, as a variance in cells² (the unit of u_a and u_e).
//!
//! The evidential head sees one fused 1/8 vector per image and cannot tell a wrong coarse cell
//! from a right one (docs/MODEL.md, "The head's own uncertainty"). Its neighbours can: on a
//! smooth surface the matches of nearby cells move by one local affine map, and a wrong cell,
//! or an offset that is off by pixels, leaves that map. This is the local-support test of
//! grid-based motion statistics (GMS) and of the neighbourhood consensus filters, turned into
//! a variance so that it adds to the network's: for match `i`,
//!
//! 1. the neighbours are the other matches whose A point lies in the `(2 R + 1)²` cells around
//!    `i`'s ([`RADIUS_CELLS`] `R` = 3: 7 x 7 cells, 56 input pixels; at most
//!    [`MAX_NEIGHBOURS`], the first found);
//! 2. their displacements `b − a` are fitted with an affine map of `a` by trimmed least
//!    squares: a plain fit, then [`IRLS_ROUNDS`] refits without the neighbours whose residual
//!    exceeds `max(2.5 · median r, 1 px)` ([`TRIM_MEDIANS`], [`TRIM_FLOOR_PX`]), so that a
//!    wrong neighbour does not drag the map (Huber weights, which keep every neighbour, left
//!    0.5 px of bias in the unit test and ranked the val errors with 0.816 against 0.836);
//! 3. the residual `r_i = |(b_i − a_i) − d(a_i)|` of `i` itself (which is left out of its own
//!    fit) gives the variance per axis `r_i² / 2`, in cells²;
//! 4. a match with fewer than [`MIN_NEIGHBOURS`] neighbours, or whose neighbours lie on a line,
//!    has no support and gets [`ISOLATED_VARIANCE`] (`R²` cells²: it could be anywhere in the
//!    window).
//!
//! The test assumes that nearby matches see one surface; at a depth edge a right match can
//! disagree with neighbours on the other surface. Measured on the rendered non-planar pose set
//! as well as on HPatches (docs/MODEL.md, "Network only").
//!
//! It runs on the network's own matches (`sure match --refine none`): the A points are cell
//! centres, so each cell holds at most one match. It uses no allocation; the cost is
//! `O(n²)` cell comparisons plus a 3 x 3 solve per round and match (about 2 ms for 1,000
//! matches on the host).

use super::Match;
use crate::error::Error;

/// Half side of the neighbourhood, in coarse cells (7 x 7 cells).
pub const RADIUS_CELLS: i32 = 3;
/// Fewest neighbours that give a match support.
pub const MIN_NEIGHBOURS: usize = 6;
/// Most neighbours used (all cells of the window but the match's own).
pub const MAX_NEIGHBOURS: usize = ((2 * RADIUS_CELLS + 1) * (2 * RADIUS_CELLS + 1) - 1) as usize;
/// Trimmed rounds after the plain least-squares fit.
pub const IRLS_ROUNDS: usize = 2;
/// A neighbour whose residual exceeds `max(TRIM_MEDIANS · median, TRIM_FLOOR_PX)` leaves the
/// next round's fit.
pub const TRIM_MEDIANS: f64 = 2.5;
/// See [`TRIM_MEDIANS`]; pixels.
pub const TRIM_FLOOR_PX: f64 = 1.0;
/// The variance of a match without support, cells² (`RADIUS_CELLS²`).
pub const ISOLATED_VARIANCE: f32 = (RADIUS_CELLS * RADIUS_CELLS) as f32;

/// Writes each match's motion-consistency variance (cells² per axis, see the module docs)
/// into `out[i]`. `cell` is the coarse cell side in the matches' pixels (8 for model-input
/// pixels). `out` must be at least as long as `matches`; a non-finite point gives
/// [`ISOLATED_VARIANCE`] to itself and is nobody's neighbour.
pub fn motion_variance(matches: &[Match], cell: f32, out: &mut [f32]) -> Result<(), Error> {
    if out.len() < matches.len() {
        return Err(Error::OutputTooSmall {
            needed: matches.len(),
            got: out.len(),
        });
    }
    if !(cell.is_finite() && cell > 0.0) {
        return Err(Error::Unsupported {
            what: "motion consistency: the cell side must be positive and finite",
        });
    }
    let cell_of = |m: &Match| -> Option<(i32, i32)> {
        let ok = m.a.iter().chain(m.b.iter()).all(|v| v.is_finite());
        // Cells beyond i32 are nobody's neighbour either: `as` saturates, and the window test
        // below is done in i64.
        ok.then(|| {
            (
                libm::floorf(m.a[0] / cell) as i32,
                libm::floorf(m.a[1] / cell) as i32,
            )
        })
    };
    let mut nb = [0u16; MAX_NEIGHBOURS];
    for (i, (m, o)) in matches.iter().zip(out.iter_mut()).enumerate() {
        *o = ISOLATED_VARIANCE;
        let Some((cx, cy)) = cell_of(m) else {
            continue;
        };
        let mut n = 0;
        for (j, q) in matches.iter().enumerate() {
            if j == i || n == MAX_NEIGHBOURS {
                continue;
            }
            if let Some((qx, qy)) = cell_of(q) {
                let near =
                    |u: i32, v: i32| (i64::from(u) - i64::from(v)).abs() <= i64::from(RADIUS_CELLS);
                if near(qx, cx) && near(qy, cy) {
                    // `j` < 2^16: callers pass at most one match per cell of a frame (1,200 at
                    // QVGA); a longer list uses its first 65,536 matches as neighbours.
                    if let Ok(j) = u16::try_from(j) {
                        nb[n] = j;
                        n += 1;
                    }
                }
            }
        }
        if n < MIN_NEIGHBOURS {
            continue;
        }
        if let Some(d) = fit_translation_at(m, matches, &nb[..n]) {
            let ex = m.b[0] - m.a[0] - d[0];
            let ey = m.b[1] - m.a[1] - d[1];
            let r2 = ex * ex + ey * ey;
            *o = 0.5 * r2 / (cell * cell);
        }
    }
    Ok(())
}

/// The displacement at `m.a` of the affine motion that `nb` (indices into `all`) fits by
/// trimmed least squares, in pixels; `None` when their A points lie on a line.
fn fit_translation_at(m: &Match, all: &[Match], nb: &[u16]) -> Option<[f32; 2]> {
    // Coordinates relative to `m.a`, so that the fit's constant term is the displacement at
    // `m.a`, in f64 (the normal equations square coordinates of up to 28 px).
    let rel = |j: u16| {
        let q = &all[usize::from(j)];
        let x = f64::from(q.a[0] - m.a[0]);
        let y = f64::from(q.a[1] - m.a[1]);
        let dx = f64::from(q.b[0] - q.a[0]);
        let dy = f64::from(q.b[1] - q.a[1]);
        (x, y, dx, dy)
    };
    let mut w = [1.0f64; MAX_NEIGHBOURS];
    let mut r = [0.0f64; MAX_NEIGHBOURS];
    let mut fit = [[0.0f64; 3]; 2];
    for round in 0..=IRLS_ROUNDS {
        if round > 0 {
            for (k, &j) in nb.iter().enumerate() {
                let (x, y, dx, dy) = rel(j);
                let ex = fit[0][0] * x + fit[0][1] * y + fit[0][2] - dx;
                let ey = fit[1][0] * x + fit[1][1] * y + fit[1][2] - dy;
                r[k] = libm::sqrt(ex * ex + ey * ey);
            }
            let mut sorted = r;
            let s = &mut sorted[..nb.len()];
            s.sort_unstable_by(f64::total_cmp);
            let med = if s.len() % 2 == 1 {
                s[s.len() / 2]
            } else {
                0.5 * (s[s.len() / 2 - 1] + s[s.len() / 2])
            };
            let c = (TRIM_MEDIANS * med).max(TRIM_FLOOR_PX);
            for (wk, &rk) in w.iter_mut().zip(&r[..nb.len()]) {
                *wk = if rk > c { 0.0 } else { 1.0 };
            }
        }
        // Normal equations of [x y 1] · fit = d over the kept neighbours.
        let mut a = [[0.0f64; 3]; 3];
        let mut bx = [0.0f64; 3];
        let mut by = [0.0f64; 3];
        for (k, &j) in nb.iter().enumerate() {
            let (x, y, dx, dy) = rel(j);
            let v = [x, y, 1.0];
            for p in 0..3 {
                for q in 0..3 {
                    a[p][q] += w[k] * v[p] * v[q];
                }
                bx[p] += w[k] * v[p] * dx;
                by[p] += w[k] * v[p] * dy;
            }
        }
        match (solve3(&a, &bx), solve3(&a, &by)) {
            (Some(x), Some(y)) => fit = [x, y],
            // The plain fit failed: the A points lie on a line.
            _ if round == 0 => return None,
            // Too few kept on a later round: the last fit stands.
            _ => break,
        }
    }
    Some([fit[0][2] as f32, fit[1][2] as f32])
}

/// `a x = b` for a symmetric 3 x 3 `a` by Cramer's rule; `None` when `a` is singular relative
/// to its scale (the points on a line).
fn solve3(a: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    // The determinant's scale: the product of the diagonal (positive for a weighted Gram
    // matrix); below 1e-9 of it the points are collinear up to rounding.
    let scale = a[0][0] * a[1][1] * a[2][2];
    if !(d.is_finite() && scale > 0.0 && d > 1e-9 * scale) {
        return None;
    }
    let mut x = [0.0f64; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut m = *a;
        for r in 0..3 {
            m[r][c] = b[r];
        }
        *xc = det(&m) / d;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::Refinement;

    fn grid(f: impl Fn(f32, f32) -> [f32; 2], w: usize, h: usize) -> [Match; 64] {
        assert!(w * h <= 64);
        let mut out = [Match {
            a: [f32::NAN; 2],
            b: [f32::NAN; 2],
            confidence: 1.0,
            aleatoric: 0.0,
            epistemic: 0.0,
            refine: Refinement::NOT_RUN,
        }; 64];
        for y in 0..h {
            for x in 0..w {
                let a = [8.0 * x as f32 + 4.0, 8.0 * y as f32 + 4.0];
                out[y * w + x].a = a;
                out[y * w + x].b = f(a[0], a[1]);
            }
        }
        out
    }

    #[test]
    fn affine_motion_is_consistent_and_an_outlier_is_not() {
        let aff = |x: f32, y: f32| [1.1 * x - 0.2 * y + 13.0, 0.15 * x + 0.9 * y - 5.0];
        let mut ms = grid(aff, 8, 8);
        // One wrong cell (two cells off) and one offset 2 px off.
        ms[27].b[0] += 16.0;
        ms[44].b[1] += 2.0;
        let mut v = [0.0f32; 64];
        motion_variance(&ms, 8.0, &mut v).unwrap();
        // The trimmed fit drops both from the others' fits: those stay near zero.
        for (i, &vi) in v.iter().enumerate() {
            match i {
                27 => assert!((vi - 0.5 * 4.0).abs() < 1e-4, "outlier {vi}"),
                44 => assert!((vi - 0.5 * (2.0f32 / 8.0).powi(2)).abs() < 1e-5, "{vi}"),
                _ => assert!(vi < 1e-8, "match {i}: {vi}"),
            }
        }
    }

    #[test]
    fn isolated_collinear_and_bad_points_get_the_isolated_variance() {
        let id = |x: f32, y: f32| [x, y];
        // One row of 8: collinear A points.
        let ms = grid(id, 8, 1);
        let mut v = [0.0f32; 8];
        motion_variance(&ms[..8], 8.0, &mut v).unwrap();
        assert!(v.iter().all(|&x| x == ISOLATED_VARIANCE));
        // A 2 x 3 block: 5 neighbours each, below MIN_NEIGHBOURS.
        let ms = grid(id, 3, 2);
        let mut v = [0.0f32; 6];
        motion_variance(&ms[..6], 8.0, &mut v).unwrap();
        assert!(v.iter().all(|&x| x == ISOLATED_VARIANCE));
        // A non-finite match is isolated and nobody's neighbour.
        let mut ms = grid(id, 4, 4);
        ms[5].b[1] = f32::INFINITY;
        let mut v = [0.0f32; 16];
        motion_variance(&ms[..16], 8.0, &mut v).unwrap();
        assert_eq!(v[5], ISOLATED_VARIANCE);
        assert!(v.iter().enumerate().all(|(i, &x)| i == 5 || x < 1e-9));
    }

    #[test]
    fn short_output_and_bad_cell_are_errors() {
        let ms = grid(|x, y| [x, y], 4, 4);
        let mut v = [0.0f32; 15];
        assert!(matches!(
            motion_variance(&ms[..16], 8.0, &mut v),
            Err(Error::OutputTooSmall {
                needed: 16,
                got: 15
            })
        ));
        let mut v = [0.0f32; 16];
        assert!(motion_variance(&ms[..16], 0.0, &mut v).is_err());
        assert!(motion_variance(&ms[..16], f32::NAN, &mut v).is_err());
        assert!(motion_variance(&[], 8.0, &mut []).is_ok());
    }

    #[test]
    fn far_cells_are_not_neighbours() {
        // Two 4 x 4 blocks, 10 cells apart, moving differently: each is consistent within
        // itself (if the blocks were neighbours, the fit would mix the two motions).
        let mut ms = grid(|x, y| [x + 3.0, y], 8, 8);
        for m in ms.iter_mut() {
            if m.a[0] > 32.0 || m.a[1] > 32.0 {
                m.a = [f32::NAN; 2];
            }
        }
        let far = grid(|x, y| [x - 20.0, y + 7.0], 4, 4);
        let mut k = 0;
        for m in ms.iter_mut().filter(|m| m.a[0].is_nan()) {
            if k < 16 {
                *m = far[k];
                m.a[0] += 80.0;
                m.b[0] += 80.0;
                k += 1;
            }
        }
        let mut v = [0.0f32; 64];
        motion_variance(&ms, 8.0, &mut v).unwrap();
        for (m, &x) in ms.iter().zip(&v) {
            if m.a[0].is_finite() {
                assert!(x < 1e-6, "{x}");
            }
        }
    }
}
