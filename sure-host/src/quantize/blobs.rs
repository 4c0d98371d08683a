//! The int8 and f16 blobs from a float model and its activation scales.

use super::*;

fn shape_of(t: &sure_core::Tensor<'_>) -> Vec<u32> {
    t.shape[..t.ndim].to_vec()
}

fn i32_spec(name: &str, shape: &[u32], v: &[i32]) -> TensorSpec {
    TensorSpec {
        name: name.to_string(),
        dtype: DType::I32,
        shape: shape.to_vec(),
        data: v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        scale: 1.0,
        zero_point: 0,
    }
}

/// Per-row symmetric int8 quantization: values and row scales.
fn quantize_rows(w: &[f32], rows: usize) -> (Vec<i8>, Vec<f32>) {
    let cols = w.len() / rows;
    let mut q = Vec::with_capacity(w.len());
    let mut s = Vec::with_capacity(rows);
    for r in 0..rows {
        let row = &w[r * cols..(r + 1) * cols];
        let m = row.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
        let sc = if m > 0.0 { m / 127.0 } else { 1.0 };
        q.extend(
            row.iter()
                .map(|&x| sure_core::quant::quantize_f32(x, 1.0 / sc)),
        );
        s.push(sc);
    }
    (q, s)
}

fn f32_of<'a>(model: &Model<'a>, key: TensorKey) -> Result<(&'a [f32], Vec<u32>)> {
    let t = model
        .get(key)
        .with_context(|| format!("missing tensor {key}"))?;
    let v = t
        .as_f32()
        .with_context(|| format!("tensor {key} is not f32 (quantize a float model)"))?;
    Ok((v, shape_of(&t)))
}

fn requant(m: f64, what: &str) -> Result<Requant> {
    Requant::from_real(m).with_context(|| format!("{what}: multiplier {m:e} cannot be represented"))
}

/// The int8 blob of the float `model` with activation `scales` (one per site).
pub fn int8_blob(model: &Model<'_>, scales: &[f32]) -> Result<Vec<u8>> {
    let cfg = *model.config();
    if scales.len() != Site::count(&cfg) {
        bail!(
            "{} activation scales for {} sites",
            scales.len(),
            Site::count(&cfg)
        );
    }
    if cfg.mlp_slope < 0.0 {
        bail!(
            "int8 needs a non-negative LeakyReLU slope (got {})",
            cfg.mlp_slope
        );
    }
    let sc = |s: Site| f64::from(scales[s.index(&cfg)]);
    let in_scale = |input: Option<Site>| input.map_or(f64::from(PIXEL_SCALE), sc);
    let mut w = BlobWriter::new(cfg);
    let mut err = None;
    for_each_required(&cfg, |key| -> Result<(), ()> {
        let r = (|| -> Result<()> {
            match role(&cfg, key) {
                WeightRole::Float => {
                    let (v, shape) = f32_of(model, key)?;
                    w.push(TensorSpec::f32(key.name().as_str(), &shape, v));
                }
                WeightRole::Requantized {
                    input,
                    out,
                    relu: _,
                } => {
                    let (v, shape) = f32_of(model, key)?;
                    // The MLP reads `[x, up(m)]` at two scales: they are folded into the
                    // weight's columns (`W'[:, :d] = W s_x`, `W'[:, d:] = W s_m`), so its input
                    // scale is 1 and each half keeps its own int8 resolution.
                    let (v, s_in) = if key.kind == TensorKind::Mlp0 {
                        let l = key.i as usize;
                        let (s_x, s_m) = (sc(x_site(&cfg, l)), sc(Site::Cat(l)));
                        (
                            fold_columns(v, shape[1] as usize, cfg.d_model, s_x, s_m),
                            1.0,
                        )
                    } else {
                        (v.to_vec(), in_scale(input))
                    };
                    let ws = push_weight_values(&mut w, key, &shape, &v);
                    let s_out = sc(out);
                    let what = key.name();
                    let rq: Vec<Requant> = ws
                        .iter()
                        .map(|&s| requant(f64::from(s) * s_in / s_out, what.as_str()))
                        .collect::<Result<_>>()?;
                    let words: Vec<i32> = rq.iter().flat_map(|r| r.to_words()).collect();
                    w.push(i32_spec(
                        sites::aux_name(key, "rq").as_str(),
                        &[shape[0], 2],
                        &words,
                    ));
                    if key.kind == TensorKind::Mlp0 {
                        let slope = f64::from(cfg.mlp_slope);
                        let rqn: Vec<i32> = ws
                            .iter()
                            .map(|&s| {
                                requant(f64::from(s) * s_in / s_out * slope, what.as_str())
                                    .map(|r| r.to_words())
                            })
                            .collect::<Result<Vec<_>>>()?
                            .into_iter()
                            .flatten()
                            .collect();
                        w.push(i32_spec(
                            sites::aux_name(key, "rqn").as_str(),
                            &[shape[0], 2],
                            &rqn,
                        ));
                    }
                }
                WeightRole::Island { .. } => {
                    let (v, shape) = f32_of(model, key)?;
                    push_weight_values(&mut w, key, &shape, v);
                }
                WeightRole::Bias { weight } => {
                    let wkey = TensorKey::new(weight, key.i as usize, key.j as usize);
                    let (wv, wshape) = f32_of(model, wkey)?;
                    let (wq, ws) = quantize_rows(wv, wshape[0] as usize);
                    let input = match role(&cfg, wkey) {
                        WeightRole::Requantized { input, .. } => input,
                        WeightRole::Island { input } => Some(input),
                        _ => bail!("bias {key} of a weight that is not int8"),
                    };
                    let s_in = in_scale(input);
                    let (b, shape) = f32_of(model, key)?;
                    let q: Vec<i32> = b
                        .iter()
                        .zip(&ws)
                        .map(|(&b, &s)| {
                            (f64::from(b) / (f64::from(s) * s_in))
                                .round()
                                .clamp(i32::MIN as f64, i32::MAX as f64)
                                as i32
                        })
                        .collect();
                    // A linear layer reading an asymmetric input computes `W (q - zp)`: the
                    // `- zp W 1` is folded into its bias (convolutions subtract the zero point
                    // per tap instead, because their padding is the real zero).
                    let zp = input.map_or(0, |s| sites::zero_point(&cfg, s));
                    let cols = wq.len() / ws.len();
                    let q: Vec<i32> = if zp != 0 && weight != TensorKind::BackboneWeight {
                        q.iter()
                            .enumerate()
                            .map(|(o, &b)| {
                                let sum: i64 = wq[o * cols..(o + 1) * cols]
                                    .iter()
                                    .map(|&v| i64::from(v))
                                    .sum();
                                (i64::from(b) - i64::from(zp) * sum)
                                    .clamp(i64::from(i32::MIN), i64::from(i32::MAX))
                                    as i32
                            })
                            .collect()
                    } else {
                        q
                    };
                    w.push(i32_spec(key.name().as_str(), &shape, &q));
                }
            }
            Ok(())
        })();
        r.map_err(|e| {
            err = Some(e);
        })
    })
    .map_err(|()| err.take().unwrap_or_else(|| anyhow!("quantization failed")))?;
    w.push(TensorSpec::f32(
        sites::ACT_SCALE,
        &[scales.len() as u32],
        scales,
    ));
    let mut layer = Vec::new();
    for l in 0..cfg.n_layers {
        // `x` enters the MLP at its own scale (folded into `mlp.0`): the identity.
        let x_to_cat = Requant::ONE;
        let pv_to_o = requant(
            f64::from(PROB_SCALE) * sc(Site::V(l)) / sc(Site::O(l)),
            "A v to o",
        )?;
        layer.extend(x_to_cat.to_words());
        layer.extend(pv_to_o.to_words());
    }
    if cfg.n_layers > 0 {
        w.push(i32_spec(
            sites::LAYER_RQ,
            &[cfg.n_layers as u32, 2, 2],
            &layer,
        ));
    }
    w.finish()
}

/// `[rows][cols]` with the first `d` columns times `s_x` and the rest times `s_m`.
fn fold_columns(w: &[f32], cols: usize, d: usize, s_x: f64, s_m: f64) -> Vec<f32> {
    w.iter()
        .enumerate()
        .map(|(k, &v)| (f64::from(v) * if k % cols < d { s_x } else { s_m }) as f32)
        .collect()
}

/// Pushes the int8 weight `key` (values `v`) and its `.wscale`; returns the row scales.
fn push_weight_values(w: &mut BlobWriter, key: TensorKey, shape: &[u32], v: &[f32]) -> Vec<f32> {
    let (q, ws) = quantize_rows(v, shape[0] as usize);
    w.push(TensorSpec {
        name: key.name().as_str().to_string(),
        dtype: DType::I8,
        shape: shape.to_vec(),
        data: q.iter().map(|&x| x as u8).collect(),
        scale: 1.0,
        zero_point: 0,
    });
    w.push(TensorSpec::f32(
        sites::aux_name(key, "wscale").as_str(),
        &[shape[0]],
        &ws,
    ));
    ws
}

/// The f16 blob of the float `model` (every tensor rounded to IEEE half).
pub fn f16_blob(model: &Model<'_>) -> Result<Vec<u8>> {
    let cfg = *model.config();
    let mut w = BlobWriter::new(cfg);
    let mut err = None;
    for_each_required(&cfg, |key| match f32_of(model, key) {
        Ok((v, shape)) => {
            let data = v
                .iter()
                .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
                .collect();
            w.push(TensorSpec {
                name: key.name().as_str().to_string(),
                dtype: DType::F16,
                shape,
                data,
                scale: 1.0,
                zero_point: 0,
            });
            Ok(())
        }
        Err(e) => {
            err = Some(e);
            Err(())
        }
    })
    .map_err(|()| {
        err.take()
            .unwrap_or_else(|| anyhow!("f16 conversion failed"))
    })?;
    w.finish()
}
