//! The paper's sine figures, to print beside ours.

/// 10-shot, 6000 meta-steps (Table "Mislabeled", clean column): CAVIA and DMCM.
pub const CLEAN_MSE: [(&str, f64); 2] = [("CAVIA", 0.0135), ("DMCM", 0.0225)];

/// Mislabeled: (method, clean, 10 %, 20 %).
pub const MISLABELED: [(&str, [f64; 3]); 2] = [("DMCM", [0.0225, 0.0476, 0.0631]), ("CAVIA", [0.0135, 0.0267, 0.0467])];

/// Zero-shot, two contexts, 500 tasks: (case, mean, ci95).
pub const ZERO_SHOT: [(&str, f64, f64); 3] = [
    ("self-adapted", 0.0578, 0.0051),
    ("recombination, full range", 0.1876, 0.0416),
    ("recombination, amplitude in [1.5, 5]", 0.0893, 0.0090),
];

/// Three-context recombination loss (restricted amplitude): with and without the loop.
pub const RECOMBINATION_LOOP: (f64, f64) = (0.069, 3.66);

/// RTX 3080Ti seconds: (method, train 400 meta-steps, adapt 300 sines).
pub const TIMING: [(&str, f64, f64); 5] = [
    ("MAML", 679.0, 15.30),
    ("CAVIA", 428.0, 4.01),
    ("DMCM(2)", 350.0, 12.04),
    ("DMCM(3)", 331.0, 18.38),
    ("DMCM(4)", 317.0, 25.20),
];

pub fn lookup(table: &[(&str, f64)], key: &str) -> Option<f64> {
    table.iter().find(|(k, _)| *k == key).map(|(_, v)| *v)
}
