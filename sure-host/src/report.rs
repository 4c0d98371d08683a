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
    let u = &r.uncertainty;
    let _ = writeln!(
        s,
        "\n### Uncertainty vs end-point error ({} matches)\n",
        u.n_matches
    );
    s.push_str(&table(
        &[
            "Spearman(EPE, u_a)",
            "Spearman(EPE, u_e)",
            "Spearman(EPE, confidence)",
            "median EPE px",
        ],
        &[vec![
            opt(u.spearman_epe_aleatoric, 3),
            opt(u.spearman_epe_epistemic, 3),
            opt(u.spearman_epe_confidence, 3),
            opt(u.median_epe, 2),
        ]],
    ));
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
