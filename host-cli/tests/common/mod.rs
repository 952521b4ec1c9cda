//! Helpers shared by the CLI's integration tests.

use std::path::Path;

/// Every line of `OUT/results.jsonl`, parsed.
pub fn results(out: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(out.join("results.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}
