//! Markdown and JSON renderings of evaluation and benchmark results.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use crate::hpatches::{EvalReport, AUC_THRESHOLDS};

/// A markdown table from a header and rows.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "| {} |", header.join(" | "));
    let _ = writeln!(
        s,
        "|{}",
        header.iter().map(|_| " --- |").collect::<String>()
    );
    for r in rows {
        let _ = writeln!(s, "| {} |", r.join(" | "));
    }
    s
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "n/a".to_string(), |x| format!("{x:.digits$}"))
}

/// The evaluation as markdown: the summary table, the uncertainty analysis, the settings.
pub fn eval_markdown(r: &EvalReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## HPatches homography estimation\n");
    let _ = writeln!(s, "Model: `{}`  ", r.model);
    let _ = writeln!(s, "Data: `{}`  ", r.root);
    let _ = writeln!(
        s,
        "Protocol: shorter side {} px, top {} matches by confidence, RANSAC threshold {:.2} px (model input), seed {}, corner error in original pixels.\n",
        r.config.short_side, r.config.top_k, r.ransac_threshold_px, r.config.seed
    );
    let head: Vec<String> = AUC_THRESHOLDS
        .iter()
        .map(|t| format!("AUC@{t}px"))
        .collect();
    let header = [
        "pairs",
        "subset",
        &head[0],
        &head[1],
        &head[2],
        "failed",
        "matches",
        "inliers",
        "match ms/pair",
        "total ms/pair",
    ];
    let rows: Vec<Vec<String>> = r
        .summaries
        .iter()
        .map(|x| {
            vec![
                x.n_pairs.to_string(),
                x.subset.clone(),
                format!("{:.1}", x.auc[0]),
                format!("{:.1}", x.auc[1]),
                format!("{:.1}", x.auc[2]),
                x.n_failed.to_string(),
                format!("{:.1}", x.mean_matches),
                format!("{:.1}", x.mean_inliers),
                format!("{:.1}", x.mean_match_ms),
                format!("{:.1}", x.mean_total_ms),
            ]
        })
        .collect();
    s.push_str(&table(&header, &rows));
    if let Some(steps) = r.summaries.first().and_then(|x| x.refine_steps_per_match) {
        let _ = writeln!(
            s,
            "\nRefinement: {steps:.2} Gauss-Newton steps per match it ran on (all pairs)."
        );
    }
    let u = &r.uncertainty;
    let _ = writeln!(
        s,
        "\n### Uncertainty vs end-point error ({} matches)\n",
        u.n_matches
    );
    s.push_str(&table(
        &["Spearman(EPE, ·)", "u_e", "u_a", "1 − confidence"],
        &[
            vec![
                "pooled".into(),
                opt(u.spearman_epe_epistemic, 3),
                opt(u.spearman_epe_aleatoric, 3),
                opt(u.spearman_epe_one_minus_confidence, 3),
            ],
            vec![
                "median per pair".into(),
                opt(u.median_pair_spearman_epe_epistemic, 3),
                opt(u.median_pair_spearman_epe_aleatoric, 3),
                opt(u.median_pair_spearman_epe_one_minus_confidence, 3),
            ],
        ],
    ));
    let _ = writeln!(
        s,
        "\nSpearman(u_a, u_e) {}; median EPE {} px (original pixels).\n",
        opt(u.spearman_aleatoric_epistemic, 3),
        opt(u.median_epe, 2)
    );
    s.push_str(&sparsification_table(u));
    s
}

/// Mean / median EPE of the matches kept when dropping the most uncertain 10/25/50 %, by u_e,
/// u_a and 1 − confidence, beside the oracle (dropping by the true error), and AUSE.
pub fn sparsification_table(u: &crate::hpatches::UncertaintyAnalysis) -> String {
    let mut s = String::new();
    let mut header = vec!["ranked by".to_string(), "all: mean / median".to_string()];
    for f in crate::uncertainty::TABLE_FRACTIONS {
        header.push(format!("drop {:.0} %: mean / median", f * 100.0));
    }
    header.push("AUSE".to_string());
    let mut rows = Vec::new();
    let named = [
        ("u_e", &u.sparsification_epistemic),
        ("u_a", &u.sparsification_aleatoric),
        ("1 − confidence", &u.sparsification_confidence),
    ];
    for (name, sp) in named {
        let Some(sp) = sp else { continue };
        let mut row = vec![
            name.to_string(),
            format!("{:.2} / {:.2}", sp.mean_epe, sp.median_epe),
        ];
        for r in &sp.rows {
            row.push(format!("{:.2} / {:.2}", r.mean_epe, r.median_epe));
        }
        row.push(format!("{:.3}", sp.ause));
        rows.push(row);
    }
    if let Some(sp) = &u.sparsification_epistemic {
        let mut row = vec![
            "oracle (true error)".to_string(),
            format!("{:.2} / {:.2}", sp.mean_epe, sp.median_epe),
        ];
        for r in &sp.rows {
            row.push(format!(
                "{:.2} / {:.2}",
                r.oracle_mean_epe, r.oracle_median_epe
            ));
        }
        row.push("0".to_string());
        rows.push(row);
    }
    let hdr: Vec<&str> = header.iter().map(String::as_str).collect();
    s.push_str(&table(&hdr, &rows));
    s
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json<T: Serialize>(value: &T, path: &Path) -> Result<()> {
    let text = serde_json::to_string_pretty(value).context("cannot serialise the report")?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write '{}'", path.display()))
}

/// Writes text to `path`.
pub fn write_text(text: &str, path: &Path) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write '{}'", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_shape() {
        let t = table(&["a", "b"], &[vec!["1".into(), "2".into()]]);
        assert_eq!(t, "| a | b |\n| --- | --- |\n| 1 | 2 |\n");
    }
}
