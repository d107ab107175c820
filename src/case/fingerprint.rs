//! What a checkpoint remembers of the case that wrote it: every value that
//! shapes the solution, so that a restart with a different case is refused
//! naming the first key that differs. Keys that a continued run may change
//! (how long it runs, what it writes, when a preconditioner is rebuilt) are
//! left out.

use super::Case;

/// Keys (dotted prefixes) that do not enter the solution.
const FREE_KEYS: [&str; 8] = [
    "output",
    "fsi.fieldsplit_reuse_growth",
    "mesh.partitioner",
    "problem.description",
    "time.t_end",
    "growth.steps",
    "growth.keep_checkpoints",
    "verification",
];

/// `key = value` lines of every solution-relevant value, sorted.
pub fn case_fingerprint(case: &Case) -> String {
    let value = toml::Value::try_from(case).unwrap_or(toml::Value::Table(toml::Table::new()));
    let mut lines = Vec::new();
    flatten("", &value, &mut lines);
    lines.retain(|l| {
        let key = l.split(" = ").next().unwrap_or("");
        !FREE_KEYS.iter().any(|f| key == *f || key.starts_with(&format!("{f}.")))
    });
    lines.sort();
    lines.join("\n")
}

fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, item) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, item, out);
            }
        }
        other => out.push(format!("{prefix} = {other}")),
    }
}

/// Keys added after checkpoints were first written, with the value that
/// does what the code did before the key existed: a checkpoint without the
/// key matches a case with that value (and the refusal of one says so).
const BEFORE_THE_KEY: [(&str, &str); 2] = [("fsi.corotate", "false"), ("fsi.newton_reference", "\"first-iterate\"")];

/// The first difference between two fingerprints, as "key: was → is".
pub fn first_difference(saved: &str, now: &str) -> Option<String> {
    let split = |s: &str| -> std::collections::BTreeMap<String, String> {
        s.lines()
            .filter_map(|l| l.split_once(" = "))
            .map(|(k, v)| (k.to_owned(), v.to_owned()))
            .collect()
    };
    let (a, b) = (split(saved), split(now));
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    let found = keys.into_iter().find_map(|k| {
        let (x, y) = (a.get(k), b.get(k));
        let before = BEFORE_THE_KEY.iter().find(|(key, _)| key == k).map(|(_, v)| *v);
        if let (None, Some(y), Some(before)) = (x, y, before) {
            return (y != before).then(|| {
                format!("{k} is not in the checkpoint (written before the key existed, as with {k} = {before}), {} in this case; set {k} = {before} to continue it", crate::error::clip(y, 40))
            });
        }
        (x != y).then(|| {
            let show = |v: Option<&String>| v.map_or("(unset)".to_string(), |v| crate::error::clip(v, 40));
            format!("{k} = {} in the checkpoint, {} in this case", show(x), show(y))
        })
    });
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_from_before_a_key_matches_the_value_that_was_the_behaviour() {
        let saved = "time.dt = 0.01";
        let legacy = "fsi.newton_reference = \"first-iterate\"\ntime.dt = 0.01";
        assert_eq!(first_difference(saved, legacy), None);
        let now = "fsi.newton_reference = \"step-start\"\ntime.dt = 0.01";
        let d = first_difference(saved, now).unwrap();
        assert!(
            d.contains("set fsi.newton_reference = \"first-iterate\" to continue it"),
            "{d}"
        );
        // A key the code does not list stays a difference.
        assert!(first_difference(saved, "fsi.other = 1\ntime.dt = 0.01").is_some());
    }

    #[test]
    fn differences_name_the_key_and_free_keys_are_ignored() {
        let a = "materials.flag.young = 1e6\ntime.dt = 0.01";
        let b = "materials.flag.young = 2e6\ntime.dt = 0.01";
        let d = first_difference(a, b).unwrap();
        assert!(
            d.starts_with("materials.flag.young = 1e6 in the checkpoint, 2e6"),
            "{d}"
        );
        assert_eq!(first_difference(a, a), None);
        assert!(first_difference(a, "time.dt = 0.01").unwrap().contains("(unset)"));
    }
}
