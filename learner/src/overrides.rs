//! Command-line changes to a run config: `--set KEY=VALUE` (dotted keys into the TOML), and
//! removing a key or section (a study arm's `remove`).

/// A `--set KEY=VALUE` of `launch` or `learner study`: a dotted key and its value, TOML (`0.5`,
/// `true`, `"text"`), a bare word a string.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    /// The dotted key.
    pub key: String,
    /// Its value.
    pub value: toml::Value,
}

impl std::str::FromStr for Override {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let (key, value) = text
            .split_once('=')
            .ok_or_else(|| format!("{text:?} is not KEY=VALUE"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(str::is_empty) {
            return Err(format!("{text:?}: bad key {key:?}"));
        }
        let value = value.trim();
        let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        Ok(Self {
            key: key.to_string(),
            value: parsed,
        })
    }
}

impl Override {
    /// Sets the key in `cfg` when its table exists there; whether it did. A study applies its
    /// overrides so to every run (`rl.iterations=30` changes the RL arms only).
    pub fn apply(&self, cfg: &mut toml::Table) -> bool {
        let Some((t, last)) = parent_table(cfg, &self.key) else {
            return false;
        };
        t.insert(last.to_string(), self.value.clone());
        true
    }

    /// Sets the key in `cfg`, creating the tables on its way (one run's config: `run.seed=3`
    /// works on a config without `[run]`); an error when a part of the key is not a table.
    pub fn set(&self, cfg: &mut toml::Table) -> std::result::Result<(), String> {
        let mut parts: Vec<&str> = self.key.split('.').collect();
        let last = parts.pop().unwrap_or_default();
        let mut t = cfg;
        for (i, p) in parts.iter().enumerate() {
            let entry = t
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            t = match entry {
                toml::Value::Table(sub) => sub,
                _ => {
                    return Err(format!(
                        "--set {}: {} is not a table",
                        self.key,
                        parts[..=i].join(".")
                    ));
                }
            };
        }
        t.insert(last.to_string(), self.value.clone());
        Ok(())
    }
}

/// The table a dotted key lives in and the key's last part (`rl.grpo.lr` → `[rl.grpo]`,
/// `lr`), if every table on the way exists.
fn parent_table<'t>(
    table: &'t mut toml::Table,
    dotted: &'t str,
) -> Option<(&'t mut toml::Table, &'t str)> {
    let mut parts: Vec<&str> = dotted.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut t = table;
    for p in parts {
        match t.get_mut(p) {
            Some(toml::Value::Table(sub)) => t = sub,
            _ => return None,
        }
    }
    Some((t, last))
}

/// Removes a top-level section or a dotted key; false when it was not there.
pub fn remove_key(table: &mut toml::Table, dotted: &str) -> bool {
    parent_table(table, dotted).is_some_and(|(t, last)| t.remove(last).is_some())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_creates_tables_and_refuses_to_descend_into_a_value() {
        let mut cfg: toml::Table = toml::from_str("[il]\nsteps = 10\n").unwrap();
        let o: Override = "run.seed=3".parse().unwrap();
        o.set(&mut cfg).unwrap();
        let o: Override = "il.steps=20".parse().unwrap();
        o.set(&mut cfg).unwrap();
        assert_eq!(cfg["run"]["seed"].as_integer(), Some(3));
        assert_eq!(cfg["il"]["steps"].as_integer(), Some(20));
        let bad: Override = "il.steps.deeper=1".parse().unwrap();
        let e = bad.set(&mut cfg).unwrap_err();
        assert!(e.contains("il.steps is not a table"), "{e}");
    }
}
