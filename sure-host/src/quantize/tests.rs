use super::*;

#[test]
fn histogram_percentile_and_mse_clip() {
    let mut h = Hist::default();
    // 10,000 values uniform in [0, 1), then one outlier at 100 (the range doubles to hold it).
    let v: Vec<f32> = (0..10_000).map(|k| k as f32 / 10_000.0).collect();
    h.add(&v);
    h.add(&[-100.0]);
    assert_eq!(h.count, 10_001);
    assert_eq!(h.max, 100.0);
    let p = h.percentile(0.5);
    assert!((p - 0.5).abs() < 0.07, "{p}");
    assert!(h.percentile(0.9999) < 1.1);
    assert_eq!(h.percentile(1.0), 100.0);
    // MSE clip: one value at 100 costs (100 - c)^2, the bulk N (c / 127)^2 / 12, so the
    // optimum is c = 100 / (1 + N / (12 127^2)) = 95.07 for N = 10,000.
    let c = h.mse_clip();
    assert!((c - 95.07).abs() < 0.5, "{c}");
    let mut bulk = Hist::default();
    let many: Vec<f32> = (0..200_000).map(|k| (k % 1000) as f32 / 1000.0).collect();
    bulk.add(&many);
    bulk.add(&[100.0]);
    // With 200,000 values in the bulk the optimum moves to 100 / (1 + 200000 / 193548) = 49.2.
    assert!((bulk.mse_clip() - 49.2).abs() < 0.6, "{}", bulk.mse_clip());
    let mut z = Hist::default();
    z.add(&[0.0, 0.0]);
    assert_eq!(z.max, 0.0);
}

#[test]
fn warp_follows_the_homography() {
    let a = GrayImage::from_fn(64, 48, |x, y| image::Luma([((x * 3 + y * 5) % 251) as u8]));
    let h = [[1.0, 0.0, 5.0], [0.0, 1.0, 3.0], [0.0, 0.0, 1.0]];
    let b = warp(&a, &h);
    assert_eq!(b.get_pixel(20, 10), a.get_pixel(15, 7));
    assert_eq!(b.get_pixel(0, 0).0[0], 0);
    let r = random_homography(320, 240, 7);
    assert_eq!(r, random_homography(320, 240, 7));
    assert_ne!(r, random_homography(320, 240, 8));
    let c = geometry::apply(&r, [0.0, 0.0]).unwrap();
    assert!(c[0].abs() <= 0.15 * 320.0 + 1e-6 && c[1].abs() <= 0.15 * 240.0 + 1e-6);
}

#[test]
fn choice_uses_the_auc_drop_only_for_a_model_that_matches() {
    let rep = |auc_f: f64, auc_q: f64, jaccard: f64| compare::CompareReport {
        float_model: String::new(),
        quant_model: String::new(),
        input: [320, 240],
        n_pairs: 1,
        jaccard,
        n_shared: 1,
        median_px: Some(0.1),
        p95_px: None,
        max_px: None,
        spearman_ua: None,
        spearman_ue: None,
        median_ratio_ua: None,
        median_ratio_ue: None,
        median_ratio_dev_ua: None,
        median_ratio_dev_ue: None,
        n_gt: 1,
        auc_float: Some([0.0, auc_f, 0.0]),
        auc_quant: Some([0.0, auc_q, 0.0]),
        auc_seeds: 1,
        auc5_drop_range: Some([auc_f - auc_q; 2]),
        tolerances: compare::Tolerances::default(),
        violations: Vec::new(),
        pairs: Vec::new(),
    };
    // The coordinates decide, not the AUC drop: a higher Jaccard wins over a smaller drop.
    assert!(choice_score(&rep(60.0, 44.0, 0.75)) < choice_score(&rep(60.0, 53.0, 0.70)));
    assert!(choice_score(&rep(3.0, 3.0, 0.62)) < choice_score(&rep(3.0, 0.0, 0.57)));
    // 8 px per unit of Jaccard, the median, and a quarter of the p95.
    let mut r = rep(60.0, 60.0, 0.9);
    r.p95_px = Some(0.4);
    assert!((choice_score(&r) - (0.1 + 0.1 + 0.8)).abs() < 1e-12);
}

#[test]
fn choice_prefers_p9999_among_ties_and_the_best_otherwise() {
    use Criterion::*;
    assert_eq!(choose(&[]), None);
    // max is best by less than the tie margin: p99.99 (first preference) is kept.
    assert_eq!(
        choose(&[(Max, 1.000), (P9999, 1.015), (Mse, 1.2)]),
        Some(P9999)
    );
    // max is better by more than the margin: max.
    assert_eq!(
        choose(&[(Max, 1.000), (P9999, 1.05), (Mse, 1.2)]),
        Some(Max)
    );
    // A single candidate is kept whatever its rank in the preference.
    assert_eq!(choose(&[(Mse, 3.0)]), Some(Mse));
    // Ties between the two later preferences: max before mse.
    assert_eq!(choose(&[(Mse, 1.0), (Max, 1.01), (P9999, 1.5)]), Some(Max));
}

#[test]
fn criteria_give_one_scale_per_site() {
    let cfg = Config::TINY;
    let mut cal = Calibrator::new(&cfg);
    cal.observe(Site::Fine, &mut [1.0, -2.54, 0.5]);
    for c in Criterion::ALL {
        let s = c.scales(&cal);
        assert_eq!(s.len(), Site::count(&cfg));
        assert_eq!(s[Site::Block(0).index(&cfg)], 1.0, "unseen site");
    }
    let max = Criterion::Max.scales(&cal)[Site::Fine.index(&cfg)];
    assert!((max - 2.54 / 127.0).abs() < 1e-7);
}
