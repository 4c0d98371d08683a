//! The Gauss-Newton side of the refinement: the template's gradient and matrix (as moments),
//! the 6x6 Cholesky solve, and [`Template`], whose fused pass gathers each iteration's
//! gradient and the B window's mean and variance. The plain forms (`jacobian`,
//! `hessian_reference`, `Template::sums_reference`, `Template::gradient_reference`) stay
//! beside them for the tests.

#[cfg(all(target_arch = "arm", target_feature = "dsp", target_feature = "fpregs"))]
use super::sampling::warped_window_sums;
#[cfg(test)]
use super::sampling::{sample, sample_fixed};
use super::sampling::{sample_warped, sample_window, warped_row_sums, WarpGrid};
use super::NP;
use crate::math;
use crate::pipeline::Frame;

/// Cholesky factorisation of the leading `n x n` block of the symmetric `h` in place (lower
/// triangle, `L L^T`). `false` when it is not positive definite.
pub(super) fn cholesky(h: &mut [[f32; NP]; NP], n: usize) -> bool {
    for j in 0..n {
        let d = h[j][j] - h[j][..j].iter().map(|v| v * v).sum::<f32>();
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = math::sqrt(d);
        h[j][j] = d;
        for i in j + 1..n {
            let s = h[i][j]
                - h[i][..j]
                    .iter()
                    .zip(&h[j][..j])
                    .map(|(x, y)| x * y)
                    .sum::<f32>();
            h[i][j] = s / d;
        }
    }
    true
}

/// Solves `L L^T x = b` for the factor from [`cholesky`], in place in `b`.
pub(super) fn cholesky_solve(l: &[[f32; NP]; NP], n: usize, b: &mut [f32; NP]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * b[k];
        }
        b[i] = s / l[i][i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k][i] * b[k];
        }
        b[i] = s / l[i][i];
    }
}

/// The Jacobian row of window pixel `(x, y)` (offsets from the centre) with template gradient
/// `(gx, gy)`: `[gx, gy]` for a translation, `[gx x, gx y, gy x, gy y, gx, gy]` for an affine
/// warp `(1 + d0) x + d1 y + d4, d2 x + (1 + d3) y + d5`. The plain form the reference
/// twins of the moment sums are written in (the fast paths fold it into moments).
#[cfg(test)]
#[inline]
pub(super) fn jacobian(n: usize, x: f32, y: f32, gx: f32, gy: f32) -> [f32; NP] {
    if n == 2 {
        [gx, gy, 0.0, 0.0, 0.0, 0.0]
    } else {
        [gx * x, gx * y, gy * x, gy * y, gx, gy]
    }
}

/// `h += jr jr^T` on the lower triangle.
#[cfg(test)]
pub(super) fn add_outer(h: &mut [[f32; NP]; NP], jr: &[f32; NP]) {
    for p in 0..NP {
        for q in 0..=p {
            h[p][q] += jr[p] * jr[q];
        }
    }
}

/// The template `tw`, its central-difference gradient `gx`, `gy` (`nw x nw`, from the sampled
/// window `t` of `nt = nw + 2` with its one-pixel rim) and the Gauss-Newton matrix
/// `sum J^T J` of the motion with `np` parameters (lower triangle). The matrix's entries are
/// moments of `gx^2`, `gx gy`, `gy^2` in the window offsets (module [`jacobian`]: each
/// affine entry is `sum g g' x^a y^b`, `a + b <= 2`), so each row keeps nine sums
/// (`sum g g' {1, x, x^2}`) in registers and folds them into the 18 moments with its `y`:
/// about 15 operations per pixel where `J J^T` took 21 multiply-adds on 21 entries in memory.
/// [`hessian_reference`] is the plain form; the tests hold them together.
pub(super) fn template_gradient(
    t: &[f32],
    nt: usize,
    nw: usize,
    np: usize,
    tw: &mut [f32],
    gx: &mut [f32],
    gy: &mut [f32],
) -> [[f32; NP]; NP] {
    let c0 = (nw / 2) as f32;
    // Moments m[g][b][a] = sum g x^a y^b for g in (gx^2, gx gy, gy^2), a + b <= 2.
    let mut m = [[[0.0f32; 3]; 3]; 3];
    for j in 0..nw {
        let y = j as f32 - c0;
        let (row_t, row_x, row_y) = (
            &mut tw[j * nw..(j + 1) * nw],
            &mut gx[j * nw..(j + 1) * nw],
            &mut gy[j * nw..(j + 1) * nw],
        );
        let mid = &t[(j + 1) * nt..(j + 2) * nt];
        let (up, down) = (&t[j * nt..(j + 1) * nt], &t[(j + 2) * nt..(j + 3) * nt]);
        // Row sums of A = gx^2, B = gx gy, C = gy^2 times 1, x, x^2.
        let mut rs = [[0.0f32; 3]; 3];
        let mut x = -c0;
        for i in 0..nw {
            let (vx, vy) = (0.5 * (mid[i + 2] - mid[i]), 0.5 * (down[i + 1] - up[i + 1]));
            row_t[i] = mid[i + 1];
            row_x[i] = vx;
            row_y[i] = vy;
            let g = [vx * vx, vx * vy, vy * vy];
            for (r, &gv) in rs.iter_mut().zip(&g) {
                let gxv = gv * x;
                r[0] += gv;
                r[1] += gxv;
                r[2] += gxv * x;
            }
            x += 1.0;
        }
        for (mg, r) in m.iter_mut().zip(&rs) {
            mg[0][0] += r[0];
            mg[0][1] += r[1];
            mg[0][2] += r[2];
            mg[1][0] += y * r[0];
            mg[1][1] += y * r[1];
            mg[2][0] += y * y * r[0];
        }
    }
    let [a, b, c] = m;
    let mut h = [[0.0f32; NP]; NP];
    if np == 2 {
        h[0][0] = a[0][0];
        h[1][0] = b[0][0];
        h[1][1] = c[0][0];
    } else {
        // jr = [gx x, gx y, gy x, gy y, gx, gy]: entry (p, q) is the moment of the two factors'
        // gradient product and offsets ([b][a] = y^b x^a).
        h[0][0] = a[0][2];
        h[1][0] = a[1][1];
        h[1][1] = a[2][0];
        h[2][0] = b[0][2];
        h[2][1] = b[1][1];
        h[2][2] = c[0][2];
        h[3][0] = b[1][1];
        h[3][1] = b[2][0];
        h[3][2] = c[1][1];
        h[3][3] = c[2][0];
        h[4][0] = a[0][1];
        h[4][1] = a[1][0];
        h[4][2] = b[0][1];
        h[4][3] = b[1][0];
        h[4][4] = a[0][0];
        h[5][0] = b[0][1];
        h[5][1] = b[1][0];
        h[5][2] = c[0][1];
        h[5][3] = c[1][0];
        h[5][4] = b[0][0];
        h[5][5] = c[0][0];
    }
    h
}

/// The plain form of [`template_gradient`]'s matrix: `sum J J^T` pixel by pixel.
#[cfg(test)]
pub(super) fn hessian_reference(gx: &[f32], gy: &[f32], nw: usize, np: usize) -> [[f32; NP]; NP] {
    let c0 = (nw / 2) as f32;
    let mut h = [[0.0f32; NP]; NP];
    for j in 0..nw {
        for i in 0..nw {
            let k = j * nw + i;
            add_outer(
                &mut h,
                &jacobian(np, i as f32 - c0, j as f32 - c0, gx[k], gy[k]),
            );
        }
    }
    h
}

/// Mean and standard deviation of `v`.
pub(super) fn mean_std(v: &[f32]) -> (f32, f32) {
    let n = v.len() as f32;
    let mean = v.iter().sum::<f32>() / n;
    let var = v.iter().map(|&x| (x - mean) * (x - mean)).sum::<f32>() / n;
    (mean, math::sqrt(var))
}

/// The A side of one match, fixed over the iterations: template values and gradient on the
/// `nw x nw` window, and the sums the fused gradient needs.
pub(super) struct Template<'t> {
    /// Read by the residual and the reference form (the fused gradient uses `sum_jt`).
    pub(super) tw: &'t [f32],
    pub(super) gx: &'t [f32],
    pub(super) gy: &'t [f32],
    pub(super) nw: usize,
    pub(super) np: usize,
    pub(super) t_mean: f32,
    pub(super) t_std: f32,
    /// `sum J(o)`.
    pub(super) sum_j: [f32; NP],
    /// `sum J(o) (T(o) - mean T)`.
    pub(super) sum_jt: [f32; NP],
}

impl<'t> Template<'t> {
    pub(super) fn new(
        tw: &'t [f32],
        gx: &'t [f32],
        gy: &'t [f32],
        nw: usize,
        np: usize,
        t_mean: f32,
        t_std: f32,
    ) -> Self {
        let c0 = (nw / 2) as f32;
        // Per row (y fixed), the sums of gx, gx x, gy, gy x, and the same times T - mean T;
        // the affine entries [gx x, gx y, gy x, gy y, gx, gy] follow with the row's y
        // ([`Template::sums_reference`] is the plain form).
        let (mut sj, mut st) = ([0.0f32; NP], [0.0f32; NP]);
        for j in 0..nw {
            let y = j as f32 - c0;
            let row = j * nw..(j + 1) * nw;
            let (tr, xr, yr) = (&tw[row.clone()], &gx[row.clone()], &gy[row]);
            let (mut g, mut gt) = ([0.0f32; 4], [0.0f32; 4]);
            let mut x = -c0;
            for i in 0..nw {
                let tc = tr[i] - t_mean;
                let (a, c) = (xr[i], yr[i]);
                let (at, ct) = (a * tc, c * tc);
                g[0] += a;
                g[1] += a * x;
                g[2] += c;
                g[3] += c * x;
                gt[0] += at;
                gt[1] += at * x;
                gt[2] += ct;
                gt[3] += ct * x;
                x += 1.0;
            }
            for (out, r) in [(&mut sj, g), (&mut st, gt)] {
                out[0] += r[1];
                out[1] += y * r[0];
                out[2] += r[3];
                out[3] += y * r[2];
                out[4] += r[0];
                out[5] += r[2];
            }
        }
        // A translation's Jacobian is [gx, gy]: the sums of the last two entries.
        let (sum_j, sum_jt) = if np == 2 {
            (
                [sj[4], sj[5], 0.0, 0.0, 0.0, 0.0],
                [st[4], st[5], 0.0, 0.0, 0.0, 0.0],
            )
        } else {
            (sj, st)
        };
        Template {
            tw,
            gx,
            gy,
            nw,
            np,
            t_mean,
            t_std,
            sum_j,
            sum_jt,
        }
    }

    /// The plain form of [`Template::new`]'s `sum J` and `sum J (T - mean T)`, pixel by pixel.
    #[cfg(test)]
    pub(super) fn sums_reference(&self) -> ([f32; NP], [f32; NP]) {
        let c0 = (self.nw / 2) as f32;
        let (mut sum_j, mut sum_jt) = ([0.0f32; NP], [0.0f32; NP]);
        for j in 0..self.nw {
            for i in 0..self.nw {
                let k = j * self.nw + i;
                let jr = jacobian(
                    self.np,
                    i as f32 - c0,
                    j as f32 - c0,
                    self.gx[k],
                    self.gy[k],
                );
                let tc = self.tw[k] - self.t_mean;
                for q in 0..NP {
                    sum_j[q] += jr[q];
                    sum_jt[q] += jr[q] * tc;
                }
            }
        }
        (sum_j, sum_jt)
    }

    /// `sum J(o)^T e(o)` for the warp `p + M o`, in one pass over the B window: with
    /// `w' = B(W(o)) - mean T`, the sums `A = sum J w'`, `sum w'`, `sum w'^2` give the
    /// normalised error's gradient as `g (A - mean(w') sum J) - sum J (T - mean T)`, `g` the
    /// ratio of the standard deviations (`g = 1`, no mean removed, without `gain_bias`).
    /// `None` when B's window is flat under `gain_bias`. `win` is scratch of `nw * nw`.
    /// [`Template::gradient_reference`] is the plain form; the tests hold them together.
    pub(super) fn gradient(
        &self,
        b: &Frame<'_>,
        p: [f32; 2],
        m: [[f32; 2]; 2],
        gain_bias: bool,
        win: &mut [f32],
    ) -> Option<[f32; NP]> {
        let (nw, np) = (self.nw, self.np);
        let c0 = (nw / 2) as f32;
        let (mut sw, mut sww) = (0.0f32, 0.0f32);
        // Per row (y fixed): with a = gx w', c = gy w', the affine sums are
        // sum a x, y sum a, sum c x, y sum c, sum a, sum c.
        let (mut ax, mut ay, mut cx, mut cy, mut sa, mut sc) = (0.0f32, 0.0, 0.0, 0.0, 0.0, 0.0);
        // An affine window inside the frame: sampled and summed row by row in one pass (the
        // samples are not stored; `win` is left as it was).
        let grid = (np != 2).then(|| WarpGrid::new(b, p, m, nw));
        let fused = grid.as_ref().filter(|g| g.corners_inside(nw));
        // On the M7 the whole window in one call (`warped_window_sums`, the same bits).
        #[cfg(all(target_arch = "arm", target_feature = "dsp", target_feature = "fpregs"))]
        let whole = fused.and_then(|g| warped_window_sums(b, g, nw, self.gx, self.gy, self.t_mean));
        #[cfg(not(all(target_arch = "arm", target_feature = "dsp", target_feature = "fpregs")))]
        let whole: Option<[f32; 8]> = None;
        if let Some(s) = whole {
            [ax, ay, cx, cy, sa, sc, sw, sww] = s;
        } else if let Some(g) = fused {
            // Every position is in [0, max] and max < 2^31 (MAX_REFINE_SIDE): i32 steps hold
            // it, as in `sample_warped`.
            let step = (g.di.0 as i32, g.di.1 as i32);
            for j in 0..nw {
                let y = j as f32 - c0;
                let row = j * nw..(j + 1) * nw;
                let (u, v) = g.at(0, j);
                let [ra, rc, rax, rcx] = warped_row_sums(
                    b,
                    (u as i32, v as i32),
                    step,
                    &self.gx[row.clone()],
                    &self.gy[row],
                    self.t_mean,
                    -c0,
                    &mut sw,
                    &mut sww,
                );
                ax += rax;
                ay += y * ra;
                cx += rcx;
                cy += y * rc;
                sa += ra;
                sc += rc;
            }
        } else {
            self.sample_b(b, p, m, win);
        }
        for j in 0..if fused.is_some() { 0 } else { nw } {
            let y = j as f32 - c0;
            let row = j * nw..(j + 1) * nw;
            let (wr, gxr, gyr) = (&win[row.clone()], &self.gx[row.clone()], &self.gy[row]);
            let (mut ra, mut rc, mut rax, mut rcx) = (0.0f32, 0.0, 0.0, 0.0);
            // `x = i - c0`, counted (exact: small integers) instead of converted.
            let mut x = -c0;
            for i in 0..nw {
                let w = wr[i] - self.t_mean;
                sw += w;
                sww += w * w;
                let (a, c) = (gxr[i] * w, gyr[i] * w);
                ra += a;
                rc += c;
                rax += a * x;
                rcx += c * x;
                x += 1.0;
            }
            ax += rax;
            ay += y * ra;
            cx += rcx;
            cy += y * rc;
            sa += ra;
            sc += rc;
        }
        let acc = if np == 2 {
            [sa, sc, 0.0, 0.0, 0.0, 0.0]
        } else {
            [ax, ay, cx, cy, sa, sc]
        };
        let mut d = [0.0f32; NP];
        if gain_bias {
            let n = (nw * nw) as f32;
            let mean = sw / n;
            let std = math::sqrt((sww / n - mean * mean).max(0.0));
            if std.is_nan() || std <= 1e-3 {
                return None;
            }
            let g = self.t_std / std;
            for q in 0..np {
                d[q] = g * (acc[q] - mean * self.sum_j[q]) - self.sum_jt[q];
            }
        } else {
            for q in 0..np {
                d[q] = acc[q] - self.sum_jt[q];
            }
        }
        Some(d)
    }

    /// B's window at the warp `p + M o` into `win` (`nw * nw`): one set of bilinear weights
    /// for the translation model, per-pixel samples for the affine one.
    pub(super) fn sample_b(&self, b: &Frame<'_>, p: [f32; 2], m: [[f32; 2]; 2], win: &mut [f32]) {
        let nw = self.nw;
        let c0 = (nw / 2) as f32;
        if self.np == 2 {
            sample_window(b, p[0] - 0.5 - c0, p[1] - 0.5 - c0, nw, win);
        } else {
            sample_warped(b, p, m, nw, win);
        }
    }

    /// Sum of squared errors of the window at the warp `p + M o`: `sum (B(W(o)) - T(o))^2`,
    /// with B's window brought to the template's mean and standard deviation under
    /// `gain_bias`. `None` when B's window is flat under `gain_bias`.
    pub(super) fn residual_ssd(
        &self,
        b: &Frame<'_>,
        p: [f32; 2],
        m: [[f32; 2]; 2],
        gain_bias: bool,
        win: &mut [f32],
    ) -> Option<f32> {
        self.sample_b(b, p, m, win);
        let (g, off) = if gain_bias {
            let (mean, std) = mean_std(win);
            if std.is_nan() || std <= 1e-3 {
                return None;
            }
            let g = self.t_std / std;
            (g, self.t_mean - g * mean)
        } else {
            (1.0, 0.0)
        };
        let mut ssd = 0.0f32;
        for (w, t) in win.iter().zip(self.tw) {
            let e = g * w + off - t;
            ssd += e * e;
        }
        Some(ssd)
    }

    /// The plain form of [`Template::gradient`]: sample the window, normalise it, take the
    /// error, accumulate.
    #[cfg(test)]
    pub(super) fn gradient_reference(
        &self,
        b: &Frame<'_>,
        p: [f32; 2],
        m: [[f32; 2]; 2],
        gain_bias: bool,
        win: &mut [f32],
    ) -> Option<[f32; NP]> {
        let (nw, np) = (self.nw, self.np);
        let c0 = (nw / 2) as f32;
        let (umax, vmax) = ((b.width - 2) as f32, (b.height - 2) as f32);
        // The affine window on the fixed-point grid, sample by sample; a translation's in f32.
        let grid = WarpGrid::new(b, p, m, nw);
        for j in 0..nw {
            for i in 0..nw {
                win[j * nw + i] = if np == 2 {
                    let (x, y) = (i as f32 - c0, j as f32 - c0);
                    let u = p[0] - 0.5 + m[0][0] * x + m[0][1] * y;
                    let v = p[1] - 0.5 + m[1][0] * x + m[1][1] * y;
                    sample(b, u.clamp(0.0, umax), v.clamp(0.0, vmax))
                } else {
                    let (u, v) = grid.clamped(i, j);
                    sample_fixed(b, u, v)
                };
            }
        }
        if gain_bias {
            let (b_mean, b_std) = mean_std(win);
            if b_std.is_nan() || b_std <= 1e-3 {
                return None;
            }
            let gain = self.t_std / b_std;
            for w in win.iter_mut() {
                *w = (*w - b_mean) * gain + self.t_mean;
            }
        }
        let mut d = [0.0f32; NP];
        for j in 0..nw {
            for i in 0..nw {
                let k = j * nw + i;
                let e = win[k] - self.tw[k];
                let jr = jacobian(np, i as f32 - c0, j as f32 - c0, self.gx[k], self.gy[k]);
                for q in 0..np {
                    d[q] += jr[q] * e;
                }
            }
        }
        Some(d)
    }
}
