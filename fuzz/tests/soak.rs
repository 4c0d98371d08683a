//! Counted runs of the fuzz targets' bodies outside libFuzzer, at full speed (libFuzzer's
//! comparison tracing slows the matcher's kernels about 20x), with the fuzz crate's overflow
//! checks and debug assertions on: structure-aware mutants of real blobs (byte flips, word
//! overwrites, truncations, the CRC repaired on 9 of 10) through the parser, and full matcher
//! runs on random frames. A panic fails the test. Counts from `SURE_SOAK_BLOBS` (default
//! 1,000,000) and `SURE_SOAK_MATCHES` (default 100,000):
//!
//!     cd fuzz && cargo test --release --test soak -- --ignored --nocapture

use sure_fuzz::{blob_case, matcher_case, micro_f32, refine_case, tiny_f16, tiny_int8, Choices};

fn count(var: &str, default: usize) -> usize {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
#[ignore = "a soak run of minutes; run with --ignored"]
fn one_million_mutated_blobs_parse_without_a_panic() {
    let n = count("SURE_SOAK_BLOBS", 1_000_000);
    let bases = [
        micro_f32().as_slice().to_vec(),
        tiny_int8().as_slice().to_vec(),
        tiny_f16().as_slice().to_vec(),
    ];
    let mut c = Choices::new(b"blob soak");
    let (mut parsed, t0) = (0usize, std::time::Instant::now());
    for k in 0..n {
        // Mostly the small micro blob (fast), every 16th a full-size one.
        let base = if k % 16 == 0 {
            &bases[1 + (k / 16) % 2]
        } else {
            &bases[0]
        };
        let mut b = base.clone();
        match c.below(4) {
            0 => {
                for _ in 0..1 + c.below(8) {
                    let at = c.below(b.len() as u64) as usize;
                    b[at] ^= 1 << c.below(8);
                }
            }
            1 => {
                // A u32 field of the header or the table set to an extreme.
                let at = (c.below((b.len().min(4096) / 4) as u64) * 4) as usize;
                let v =
                    [0u32, 1, 0x7FFF_FFFF, 0x8000_0000, 0xFFFF_FFF0, u32::MAX][c.below(6) as usize];
                b[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            2 => b.truncate(c.below(b.len() as u64) as usize),
            _ => {
                let at = c.below(b.len() as u64) as usize;
                let v = c.next().to_le_bytes();
                let n = v.len().min(b.len() - at);
                b[at..at + n].copy_from_slice(&v[..n]);
            }
        }
        if c.below(10) != 0 {
            sure_host::blob_writer::fix_crc(&mut b);
        }
        let aligned = sure_host::engine::AlignedBytes::copy_from(&b);
        if sure_core::Model::from_bytes(aligned.as_slice()).is_ok() {
            parsed += 1;
        }
        blob_case(&b);
    }
    println!(
        "blob soak: {n} mutants, {parsed} parsed, no panic, {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
#[ignore = "a soak run of minutes; run with --ignored"]
fn a_hundred_thousand_matcher_runs_without_a_panic() {
    let n = count("SURE_SOAK_MATCHES", 100_000);
    let mut c = Choices::new(b"matcher soak");
    let t0 = std::time::Instant::now();
    let mut input = vec![0u8; 256];
    for _ in 0..n {
        let len = 1 + c.below(256) as usize;
        for v in input[..len].iter_mut() {
            *v = c.next() as u8;
        }
        matcher_case(&input[..len]);
        refine_case(&input[..len]);
    }
    println!(
        "matcher soak: {n} matcher runs (and as many refinement runs), no panic, {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}
