use crate::kernels::Weight;

/// `out[o] = bias[o] + sum_i w[o][i] x[i]` with `w` `[out.len()][x.len()]`.
pub fn linear_f32<W: Weight>(x: &[f32], w: &[W], bias: Option<&[W]>, out: &mut [f32]) {
    let n_in = x.len();
    for (o, ov) in out.iter_mut().enumerate() {
        let acc = dot_f32(&w[o * n_in..(o + 1) * n_in], x);
        *ov = match bias {
            Some(b) => acc + b[o].f32(),
            None => acc,
        };
    }
}

/// `sum_i a[i] b[i]`, accumulated in four lanes (the order an optimized kernel also uses).
#[inline]
pub fn dot_f32<W: Weight>(a: &[W], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; 4];
    let chunks = n / 4;
    for k in 0..chunks {
        let (x, y) = (&a[4 * k..4 * k + 4], &b[4 * k..4 * k + 4]);
        acc[0] += x[0].f32() * y[0];
        acc[1] += x[1].f32() * y[1];
        acc[2] += x[2].f32() * y[2];
        acc[3] += x[3].f32() * y[3];
    }
    let mut tail = 0.0;
    for k in 4 * chunks..n {
        tail += a[k].f32() * b[k];
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}
