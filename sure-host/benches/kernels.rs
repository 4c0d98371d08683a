//! Criterion benches of the hot f32 kernels of `sure-core` at the shapes of the `tiny` model at
//! 320x240, of the whole matcher, and of the host's RANSAC (the hot loop of `sure eval`).
//!
//! Run: `cargo bench -p sure-host --bench kernels` (add `-- conv3x3` to pick one). Each f32
//! kernel with an int8 twin is benched beside it at the same shape (`*_i8` groups).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sure_core::kernels::{conv3x3, linear, norm, similarity, softmax};

/// Deterministic pseudo-random values in [-1, 1).
fn values(n: usize, seed: u32) -> Vec<f32> {
    let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x >> 8) as f32 / (1u32 << 23) as f32 - 1.0
        })
        .collect()
}

fn bench_conv3x3(c: &mut Criterion) {
    let mut g = c.benchmark_group("conv3x3_row_f32");
    // (name, c_in, w_in, c_out, stride): tiny's stage 1 block, stage 2 entry, stage 3 block.
    for (name, c_in, w_in, c_out, stride) in [
        ("s1_8x160_to_8", 8, 160, 8, 1),
        ("s2_8x160_to_16_s2", 8, 160, 16, 2),
        ("s3_32x40_to_32", 32, 40, 32, 1),
    ] {
        let rows: Vec<Vec<f32>> = (0..3).map(|k| values(c_in * w_in, k)).collect();
        let weight = values(c_out * c_in * 9, 7);
        let bias = values(c_out, 8);
        let w_out = (w_in - 1) / stride + 1;
        let mut out = vec![0.0; c_out * w_out];
        g.throughput(Throughput::Elements((c_out * w_out * c_in * 9) as u64));
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                conv3x3::conv3x3_row_f32(
                    [Some(&rows[0]), Some(&rows[1]), Some(&rows[2])],
                    c_in,
                    w_in,
                    stride,
                    black_box(&weight),
                    &bias,
                    true,
                    &mut out,
                );
                black_box(&out);
            })
        });
    }
    g.finish();
}

/// Deterministic int8 values.
fn values_i8(n: usize, seed: u32) -> Vec<i8> {
    values(n, seed)
        .into_iter()
        .map(|v| (v * 127.0) as i8)
        .collect()
}

fn requants(n: usize) -> Vec<sure_core::quant::Requant> {
    (0..n)
        .map(|i| {
            sure_core::quant::Requant::from_real(0.002 + i as f64 * 1e-5).expect("valid multiplier")
        })
        .collect()
}

fn bench_conv3x3_i8(c: &mut Criterion) {
    let mut g = c.benchmark_group("conv3x3_row_i8");
    for (name, c_in, w_in, c_out, stride) in [
        ("s1_8x160_to_8", 8, 160, 8, 1),
        ("s2_8x160_to_16_s2", 8, 160, 16, 2),
        ("s3_32x40_to_32", 32, 40, 32, 1),
    ] {
        let rows: Vec<Vec<i8>> = (0..3).map(|k| values_i8(c_in * w_in, k)).collect();
        let weight = values_i8(c_out * c_in * 9, 7);
        let bias: Vec<i32> = (0..c_out as i32).map(|i| i * 17 - 100).collect();
        let rq = requants(c_out);
        let l = conv3x3::ConvRowI8 {
            c_in,
            w_in,
            stride,
            weight: &weight,
            bias: &bias,
            rq: &rq,
            zp: [0, 0],
            relu: true,
        };
        let rows = [Some(&rows[0][..]), Some(&rows[1][..]), Some(&rows[2][..])];
        let mut out = vec![0i8; c_out * l.w_out()];
        g.throughput(Throughput::Elements((c_out * l.w_out() * c_in * 9) as u64));
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                conv3x3::conv3x3_row_i8(rows, black_box(&l), &mut out);
                black_box(&out);
            })
        });
        // The im2col twin (what the host's backbone calls), same shape and inputs.
        let mut cols = vec![0i8; conv3x3::im2col_len(c_in, w_in, stride)];
        g.bench_function(BenchmarkId::new("im2col", name), |b| {
            b.iter(|| {
                conv3x3::conv3x3_row_i8_gemm(rows, black_box(&l), &mut cols, &mut out);
                black_box(&out);
            })
        });
        // The Winograd twin (the M7's choice at stride 1; its portable form here).
        if stride == 1 {
            let mut scratch = vec![0u32; conv3x3::wino_words(c_in, w_in)];
            g.bench_function(BenchmarkId::new("winograd", name), |b| {
                b.iter(|| {
                    let wrote =
                        conv3x3::conv3x3_row_i8_wino(rows, black_box(&l), &mut scratch, &mut out);
                    black_box((wrote, &out));
                })
            });
        }
    }
    g.finish();
}

fn bench_linear_i8(c: &mut Criterion) {
    let mut g = c.benchmark_group("linear_i8");
    for (name, n_in, n_out) in [
        ("mlp0_64_to_64", 64, 64),
        ("q_proj_32_to_32", 32, 32),
        ("head1_64_to_19", 64, 19),
    ] {
        let x = values_i8(n_in, 1);
        let w = values_i8(n_in * n_out, 2);
        let bias: Vec<i32> = (0..n_out as i32).collect();
        let mut out = vec![0i32; n_out];
        g.throughput(Throughput::Elements((n_in * n_out) as u64));
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                linear::linear_i8(black_box(&x), &w, Some(&bias), &mut out);
                black_box(&out);
            })
        });
        g.bench_function(BenchmarkId::new("fast", name), |b| {
            b.iter(|| {
                linear::linear_i8_fast(black_box(&x), &w, Some(&bias), &mut out);
                black_box(&out);
            })
        });
    }
    g.finish();
}

fn bench_linear(c: &mut Criterion) {
    let mut g = c.benchmark_group("linear_f32");
    // The attention MLP's first layer (2d -> 2d, d = 32) and the head's first layer (64 -> 64).
    for (name, n_in, n_out) in [
        ("mlp0_64_to_64", 64, 64),
        ("q_proj_32_to_32", 32, 32),
        ("head1_64_to_19", 64, 19),
    ] {
        let x = values(n_in, 1);
        let w = values(n_in * n_out, 2);
        let bias = values(n_out, 3);
        let mut out = vec![0.0; n_out];
        g.throughput(Throughput::Elements((n_in * n_out) as u64));
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                linear::linear_f32(black_box(&x), &w, Some(&bias), &mut out);
                black_box(&out);
            })
        });
    }
    g.finish();
}

fn bench_similarity(c: &mut Criterion) {
    let mut g = c.benchmark_group("dual_softmax_mnn_f32");
    g.sample_size(20);
    // Coarse matching at 320x240 (1200 x 1200 cells, d = 32) and 160x120 (300 x 300).
    for (name, n, d) in [("320x240", 1200, 32), ("160x120", 300, 32)] {
        let a = values(n * d, 1);
        let bfeat = values(n * d, 2);
        let mut bufs: Vec<Vec<f32>> = (0..10).map(|_| vec![0.0; n]).collect();
        g.throughput(Throughput::Elements((2 * n * n * d) as u64));
        g.bench_function(BenchmarkId::from_parameter(name), |bch| {
            bch.iter(|| {
                let [row_max, row_sum, col_max, col_sum, row_best, row_arg, col_best, col_arg, s_row, p_row] = &mut bufs[..] else { unreachable!() };
                let mut s = similarity::DualSoftmaxScratch { row_max, row_sum, col_max, col_sum, row_best, row_arg, col_best, col_arg, s_row, p_row };
                similarity::dual_softmax_mnn_f32(black_box(&a), &bfeat, d, 1.0 / (d as f32 * 0.1), &mut s, |_, _, _| {});
                black_box(&s.row_best);
            })
        });
    }
    g.finish();
}

fn bench_similarity_i8(c: &mut Criterion) {
    let mut g = c.benchmark_group("dual_softmax_mnn_i8");
    g.sample_size(10);
    // Coarse matching at 160x120 (300 x 300 cells, d = 32): the reference twin and the fast one.
    let (n, d) = (300, 32);
    let a = values_i8(n * d, 1);
    let bfeat = values_i8(n * d, 2);
    let mut bufs: Vec<Vec<f32>> = (0..10).map(|_| vec![0.0; n]).collect();
    g.throughput(Throughput::Elements((2 * n * n * d) as u64));
    for fast in [false, true] {
        let id = BenchmarkId::new(if fast { "fast" } else { "ref" }, "160x120");
        g.bench_function(id, |bch| {
            bch.iter(|| {
                let [row_max, row_sum, col_max, col_sum, row_best, row_arg, col_best, col_arg, s_row, p_row] = &mut bufs[..] else { unreachable!() };
                let mut s = similarity::DualSoftmaxScratch { row_max, row_sum, col_max, col_sum, row_best, row_arg, col_best, col_arg, s_row, p_row };
                let scale = 1e-4;
                if fast {
                    similarity::dual_softmax_mnn_i8_fast(black_box(&a), &bfeat, d, scale, 0.2, &mut s);
                } else {
                    similarity::dual_softmax_mnn_i8(black_box(&a), &bfeat, d, scale, &mut s, false, |_, _, _| {});
                }
                black_box(&s.row_best);
            })
        });
    }
    g.finish();
}

fn bench_small(c: &mut Criterion) {
    let gamma = values(32, 1);
    let beta = values(32, 2);
    let mut x = values(32, 3);
    c.bench_function("layer_norm_f32/d32", |b| {
        b.iter(|| {
            norm::layer_norm_f32(black_box(&mut x), &gamma, &beta, 1e-5);
        })
    });
    let mut s = values(80, 4);
    c.bench_function("softmax_f32/80", |b| {
        b.iter(|| {
            softmax::softmax_f32(black_box(&mut s));
        })
    });
}

fn bench_ransac(c: &mut Criterion) {
    use sure_host::geometry;
    let h = [[0.95, 0.05, 10.0], [-0.04, 1.02, -6.0], [1e-4, -5e-5, 1.0]];
    let src: Vec<[f64; 2]> = (0..1000)
        .map(|i| [f64::from(i % 40) * 8.0 + 4.0, f64::from(i / 40) * 8.0 + 4.0])
        .collect();
    let noise = values(2000, 9);
    let dst: Vec<[f64; 2]> = src
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let q = geometry::apply(&h, *p).unwrap();
            // 30 % outliers.
            let k = if i % 10 < 3 { 40.0 } else { 0.5 };
            [
                q[0] + f64::from(noise[2 * i]) * k,
                q[1] + f64::from(noise[2 * i + 1]) * k,
            ]
        })
        .collect();
    let params = geometry::RansacParams {
        threshold: 1.5,
        ..Default::default()
    };
    c.bench_function("ransac_homography/1000_matches_30pct_outliers", |b| {
        b.iter(|| black_box(geometry::ransac_homography(&src, &dst, &params)))
    });
}

criterion_group!(
    benches,
    bench_conv3x3,
    bench_conv3x3_i8,
    bench_linear,
    bench_linear_i8,
    bench_similarity,
    bench_similarity_i8,
    bench_small,
    bench_ransac
);
criterion_main!(benches);
