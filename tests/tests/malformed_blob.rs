//! Every malformed `.sure` blob is an error value, never a panic: a table of targeted
//! corruptions with the error each must give, then byte flips and truncations over a whole
//! valid blob (with and without a repaired checksum), and runs of the matcher on blobs whose
//! weights were flipped.

use sure_core::blob::{TensorKey, TensorKind, CONFIG_LEN, ENTRY_LEN, HEADER_LEN};
use sure_core::{arena_bytes, BlobError, Config, Frame, Match, Matcher, Model};
use sure_host::blob_writer::{fix_crc, random_blob, BlobWriter, TensorSpec};
use sure_host::engine::AlignedBytes;

/// A small config (every code path of tiny, few bytes) for exhaustive corruption loops.
fn micro() -> Config {
    sure_host::blob_writer::micro_config()
}

const TABLE: usize = HEADER_LEN + CONFIG_LEN;

fn entry(i: usize) -> usize {
    TABLE + i * ENTRY_LEN
}

fn parse(bytes: &[u8]) -> Result<(), BlobError> {
    let a = AlignedBytes::copy_from(bytes);
    Model::from_bytes(a.as_slice()).map(|_| ())
}

fn put_u32(b: &mut [u8], off: usize, v: u32) {
    b[off..off + 4].copy_from_slice(&v.to_le_bytes());
}

fn get_u32(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes([b[off], b[off + 1], b[off + 2], b[off + 3]])
}

/// The writer's tensors for `cfg` (random values), for cases that need a different table.
fn specs(cfg: &Config) -> Vec<TensorSpec> {
    let mut v = Vec::new();
    let _ = sure_core::blob::for_each_required(cfg, |key| {
        let shape: Vec<u32> = sure_core::blob::expected_shape(cfg, key)
            .into_iter()
            .filter(|&d| d != 0)
            .collect();
        let n: usize = shape.iter().map(|&d| d as usize).product();
        v.push(TensorSpec::f32(key.name().as_str(), &shape, &vec![0.25; n]));
        Ok::<(), ()>(())
    });
    v
}

fn write(cfg: Config, t: Vec<TensorSpec>) -> Vec<u8> {
    let mut w = BlobWriter::new(cfg);
    for s in t {
        w.push(s);
    }
    w.finish().unwrap()
}

#[test]
fn valid_blobs_parse() {
    parse(&random_blob(&micro(), 1).unwrap()).unwrap();
    parse(&random_blob(&Config::TINY, 1).unwrap()).unwrap();
}

/// The config's `tau_c_cells` (offset 152) goes through the writer and the parser unchanged,
/// and a zero there (every blob written before the field) reads as 0: `tau_c` at every grid.
#[test]
fn tau_c_cells_round_trips_and_defaults_to_zero() {
    for cells in [0, 1, 1200, 1 << 24] {
        let cfg = Config {
            tau_c_cells: cells,
            ..micro()
        };
        let blob = AlignedBytes::copy_from(&random_blob(&cfg, 1).unwrap());
        assert_eq!(get_u32(blob.as_slice(), HEADER_LEN + 152), cells);
        let model = Model::from_bytes(blob.as_slice()).unwrap();
        assert_eq!(model.config().tau_c_cells, cells);
        assert_eq!(*model.config(), cfg);
    }
}

#[test]
fn table_of_malformed_blobs() {
    let good = random_blob(&micro(), 7).unwrap();
    let n = good.len();
    type Edit = Box<dyn Fn(&mut Vec<u8>)>;
    // (what, edit, repair the CRC afterwards, the expected error)
    type Case = (&'static str, Edit, bool, fn(&BlobError) -> bool);
    let cases: Vec<Case> = vec![
        ("empty", Box::new(|b| b.clear()), false, |e| {
            matches!(e, BlobError::TooShort { needed: 64, got: 0 })
        }),
        ("63 bytes", Box::new(|b| b.truncate(63)), false, |e| {
            matches!(e, BlobError::TooShort { got: 63, .. })
        }),
        ("bad magic", Box::new(|b| b[0] = b'X'), false, |e| {
            *e == BlobError::BadMagic
        }),
        ("version 2.0", Box::new(|b| b[8] = 2), false, |e| {
            *e == BlobError::UnsupportedVersion { major: 2, minor: 0 }
        }),
        ("version 1.1", Box::new(|b| b[10] = 1), false, |e| {
            *e == BlobError::UnsupportedVersion { major: 1, minor: 1 }
        }),
        (
            "truncated by one byte",
            Box::new(|b| {
                b.pop();
            }),
            false,
            |e| matches!(e, BlobError::TooShort { .. }),
        ),
        (
            "truncated to half",
            Box::new(|b| b.truncate(b.len() / 2)),
            false,
            |e| matches!(e, BlobError::TooShort { .. }),
        ),
        ("trailing byte", Box::new(|b| b.push(0)), false, |e| {
            matches!(e, BlobError::LengthMismatch { .. })
        }),
        (
            "flipped weight byte",
            Box::new(|b| {
                let k = b.len() - 20;
                b[k] ^= 0x10;
            }),
            false,
            |e| matches!(e, BlobError::Checksum { .. }),
        ),
        ("header_len", Box::new(|b| put_u32(b, 20, 65)), true, |e| {
            matches!(
                e,
                BlobError::BadLayout {
                    field: "header_len",
                    value: 65
                }
            )
        }),
        ("entry_len", Box::new(|b| put_u32(b, 40, 64)), true, |e| {
            matches!(
                e,
                BlobError::BadLayout {
                    field: "entry_len",
                    ..
                }
            )
        }),
        (
            "n_tensors too large",
            Box::new(|b| put_u32(b, 36, 1_000_000)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadLayout {
                        field: "n_tensors",
                        ..
                    }
                )
            },
        ),
        (
            "n_tensors one more",
            Box::new(|b| {
                let v = get_u32(b, 36);
                put_u32(b, 36, v + 1);
            }),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadLayout {
                        field: "data_offset",
                        ..
                    }
                )
            },
        ),
        (
            "data_len",
            Box::new(|b| {
                let v = get_u32(b, 48);
                put_u32(b, 48, v - 16);
            }),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadLayout {
                        field: "data_len",
                        ..
                    }
                )
            },
        ),
        ("reserved header byte", Box::new(|b| b[60] = 1), true, |e| {
            *e == BlobError::Reserved { offset: 60 }
        }),
        (
            "config input code",
            Box::new(|b| put_u32(b, HEADER_LEN, 7)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "input",
                        value: 7
                    }
                )
            },
        ),
        (
            "config d_model != widths[3]",
            Box::new(|b| put_u32(b, HEADER_LEN + 52, 16)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "d_model",
                        ..
                    }
                )
            },
        ),
        (
            "config strides",
            Box::new(|b| put_u32(b, HEADER_LEN + 36, 1)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "strides",
                        ..
                    }
                )
            },
        ),
        (
            "config nhead",
            Box::new(|b| put_u32(b, HEADER_LEN + 56, 3)),
            true,
            |e| matches!(e, BlobError::BadConfig { field: "nhead", .. }),
        ),
        (
            "config tau NaN",
            Box::new(|b| put_u32(b, HEADER_LEN + 88, f32::NAN.to_bits())),
            true,
            |e| matches!(e, BlobError::BadConfig { field: "tau", .. }),
        ),
        (
            "config n_bins 1",
            Box::new(|b| put_u32(b, HEADER_LEN + 124, 1)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "n_bins",
                        ..
                    }
                )
            },
        ),
        (
            "config quantile 2.0",
            Box::new(|b| {
                b[HEADER_LEN + 132..HEADER_LEN + 140].copy_from_slice(&2.0f64.to_le_bytes())
            }),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "quantile_a",
                        ..
                    }
                )
            },
        ),
        (
            "config layer mask past n_layers",
            Box::new(|b| put_u32(b, HEADER_LEN + 64, 0b110)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "layer_types",
                        ..
                    }
                )
            },
        ),
        (
            "config tau_c_cells above 2^24",
            Box::new(|b| put_u32(b, HEADER_LEN + 152, (1 << 24) + 1)),
            true,
            |e| {
                matches!(
                    e,
                    BlobError::BadConfig {
                        field: "tau_c_cells",
                        ..
                    }
                )
            },
        ),
        (
            "config reserved",
            Box::new(|b| b[HEADER_LEN + 159] = 1),
            true,
            |e| matches!(e, BlobError::Reserved { .. }),
        ),
        (
            "empty name",
            Box::new(|b| b[entry(0)..entry(0) + 48].fill(0)),
            true,
            |e| *e == BlobError::BadName { index: 0 },
        ),
        (
            "name not NUL-padded",
            Box::new(|b| b[entry(1) + 46] = b'x'),
            true,
            |e| *e == BlobError::BadName { index: 1 },
        ),
        (
            "name without NUL",
            Box::new(|b| b[entry(2)..entry(2) + 48].fill(b'a')),
            true,
            |e| *e == BlobError::BadName { index: 2 },
        ),
        (
            "name not UTF-8",
            Box::new(|b| b[entry(0)] = 0xFF),
            true,
            |e| *e == BlobError::BadName { index: 0 },
        ),
        (
            "unknown dtype",
            Box::new(|b| b[entry(3) + 48] = 9),
            true,
            |e| *e == BlobError::UnknownDtype { index: 3, code: 9 },
        ),
        ("rank 0", Box::new(|b| b[entry(0) + 49] = 0), true, |e| {
            *e == BlobError::BadShape { index: 0 }
        }),
        ("rank 5", Box::new(|b| b[entry(0) + 49] = 5), true, |e| {
            *e == BlobError::BadShape { index: 0 }
        }),
        (
            "zero dimension",
            Box::new(|b| put_u32(b, entry(0) + 52, 0)),
            true,
            |e| *e == BlobError::BadShape { index: 0 },
        ),
        (
            "dimension past rank",
            Box::new(|b| put_u32(b, entry(1) + 56, 3)),
            true,
            |e| *e == BlobError::BadShape { index: 1 },
        ),
        (
            "byte length",
            Box::new(|b| {
                let v = get_u32(b, entry(0) + 72);
                put_u32(b, entry(0) + 72, v + 4);
            }),
            true,
            |e| matches!(e, BlobError::SizeMismatch { index: 0, .. }),
        ),
        (
            "misaligned tensor",
            Box::new(|b| {
                let v = get_u32(b, entry(4) + 68);
                put_u32(b, entry(4) + 68, v + 4);
            }),
            true,
            |e| matches!(e, BlobError::TensorMisaligned { index: 4, .. }),
        ),
        (
            "tensor past the data",
            Box::new(|b| put_u32(b, entry(5) + 68, 1 << 20)),
            true,
            |e| matches!(e, BlobError::TensorOutOfBounds { index: 5, .. }),
        ),
        (
            // offset + nbytes wrapped to a small end in a 32-bit usize (a panic on the M7).
            "tensor offset near 2^32",
            Box::new(|b| put_u32(b, entry(0) + 68, 0xFFFF_FFF0)),
            true,
            |e| {
                matches!(e, BlobError::TensorOutOfBounds { index: 0, end, .. }
                    if *end as u64 > 0xFFFF_FFF0)
            },
        ),
        (
            "overlapping tensors",
            Box::new(|b| {
                let v = get_u32(b, entry(2) + 68);
                put_u32(b, entry(3) + 68, v);
            }),
            true,
            |e| {
                *e == BlobError::TensorOverlap {
                    index: 3,
                    previous: 2,
                }
            },
        ),
        (
            "f32 with a scale",
            Box::new(|b| put_u32(b, entry(0) + 76, 0.5f32.to_bits())),
            true,
            |e| *e == BlobError::BadQuant { index: 0 },
        ),
        (
            "entry reserved",
            Box::new(|b| b[entry(0) + 90] = 1),
            true,
            |e| matches!(e, BlobError::Reserved { .. }),
        ),
        (
            "duplicate name",
            Box::new(|b| {
                let (s, d) = (entry(0), entry(2));
                b.copy_within(s..s + 48, d);
            }),
            true,
            |e| *e == BlobError::DuplicateName { index: 2, first: 0 },
        ),
        (
            "unknown tensor name (so one is missing)",
            Box::new(|b| b[entry(0)] = b'X'),
            true,
            |e| {
                *e == BlobError::MissingTensor {
                    key: TensorKey::new(TensorKind::BackboneWeight, 0, 0),
                }
            },
        ),
    ];
    assert!(cases.len() >= 40);
    for (what, edit, repair, expect) in &cases {
        let mut b = good.clone();
        edit(&mut b);
        if *repair {
            fix_crc(&mut b);
        }
        match parse(&b) {
            Ok(()) => panic!("{what}: parsed"),
            Err(e) => {
                assert!(expect(&e), "{what}: unexpected error {e:?} ({e})");
                assert!(!e.to_string().is_empty());
            }
        }
    }
    assert_eq!(n, good.len());
}

#[test]
fn shapes_and_missing_tensors_against_the_config() {
    let cfg = micro();
    // A missing tensor.
    let mut t = specs(&cfg);
    let gone = t.remove(5);
    let err = parse(&write(cfg, t)).unwrap_err();
    assert!(matches!(err, BlobError::MissingTensor { .. }), "{err:?}");
    assert!(err.to_string().contains(&gone.name), "{err}");
    // A shape with the right size but the wrong dimensions (transposed).
    let mut t = specs(&cfg);
    let k = t
        .iter()
        .position(|s| s.name == "fusion.proj2.weight")
        .unwrap();
    t[k].shape.reverse();
    let err = parse(&write(cfg, t)).unwrap_err();
    assert_eq!(
        err,
        BlobError::WrongShape {
            key: TensorKey::new(TensorKind::Proj2Weight, 0, 0),
            expected: [8, 4, 0, 0],
            got: [4, 8, 0, 0],
        }
    );
    // A config that disagrees with the tensors (more blocks than stored).
    let mut more = cfg;
    more.blocks[3] = 2;
    let err = parse(&write(more, specs(&cfg))).unwrap_err();
    assert_eq!(
        err,
        BlobError::MissingTensor {
            key: TensorKey::new(TensorKind::BackboneWeight, 3, 1)
        }
    );
    // A misaligned start (same bytes one byte off a 16-byte boundary).
    let good = random_blob(&cfg, 3).unwrap();
    let mut buf = AlignedBytes::zeroed(good.len() + 1);
    buf.as_mut_slice()[1..].copy_from_slice(&good);
    assert_eq!(
        Model::from_bytes(&buf.as_slice()[1..]).err(),
        Some(BlobError::Misaligned { address_mod_16: 1 })
    );
}

#[test]
fn flips_and_truncations_never_panic() {
    let good = random_blob(&micro(), 11).unwrap();
    let mut parsed_after_repair = 0;
    let data_start = get_u32(&good, 44) as usize;
    // Every byte of the header, the config and the first three table entries; every 5th byte
    // of the rest of the table and every 13th of the data (debug builds are slow).
    let dense = entry(3);
    let positions = (0..dense)
        .chain((dense..data_start).step_by(5))
        .chain((data_start..good.len()).step_by(13));
    for pos in positions {
        for mask in [0x01u8, 0xFF] {
            let mut b = good.clone();
            b[pos] ^= mask;
            // Unrepaired: the checksum (or an earlier header check) must catch every flip.
            assert!(
                parse(&b).is_err(),
                "flip {mask:#x} at {pos} parsed without a CRC repair"
            );
            // Repaired: the structural checks run; any result but a panic is fine.
            fix_crc(&mut b);
            if parse(&b).is_ok() {
                parsed_after_repair += 1;
            }
        }
    }
    // Weight bytes are free to change, so some repaired flips parse; header/table ones do not.
    assert!(parsed_after_repair > 0);
    println!(
        "blob of {} bytes, {} tensors",
        good.len(),
        get_u32(&good, 36)
    );
    for len in 0..good.len() {
        assert!(parse(&good[..len]).is_err(), "truncated to {len} parsed");
    }
}

#[test]
fn matcher_survives_corrupted_weights() {
    // Flips in the weights that keep the blob valid (CRC repaired): the matcher runs (NaN or
    // huge weights included) and returns without panicking.
    let cfg = micro();
    let good = random_blob(&cfg, 5).unwrap();
    let (w, h) = (32, 24);
    let px: Vec<u8> = (0..w * h).map(|k| (k * 37 % 251) as u8).collect();
    let frame = Frame::new(&px, w, h);
    let data_start = get_u32(&good, 44) as usize;
    let mut ran = 0;
    for step in 0..64 {
        let mut b = good.clone();
        let pos = data_start + (step * 97) % (good.len() - data_start);
        b[pos] ^= if step % 2 == 0 { 0x7F } else { 0xFF };
        fix_crc(&mut b);
        let a = AlignedBytes::copy_from(&b);
        let Ok(model) = Model::from_bytes(a.as_slice()) else {
            continue;
        };
        let mut arena = AlignedBytes::zeroed(arena_bytes(&cfg, w, h));
        let mut m = Matcher::new(&model, arena.as_mut_slice(), w, h).unwrap();
        let mut out = vec![Match::default(); m.max_matches()];
        let _ = m.match_pair(&frame, &frame, &mut out);
        ran += 1;
    }
    assert!(ran > 32);
}
