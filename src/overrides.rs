//! `KEY=VALUE` overrides of a TOML file's keys before it is read (`--set` of `bennunet
//! dataset` and `bennunet refilter`): one rule for every command that takes them.

/// Applies `sets` to `table` in order: a dotted key reaches into tables (made where
/// missing: `augment.roll_deg=[-50, 50]`, `filter.refined_bias_share=0.1`), a value that
/// is not TOML is taken as a string (`name=effects_rr`). Err: what is wrong with which
/// `--set`.
pub fn apply(table: &mut toml::Table, sets: &[String]) -> Result<(), String> {
    for set in sets {
        let (key, value) = set.split_once('=').ok_or_else(|| format!("--set '{set}': expected KEY=VALUE"))?;
        let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.to_string())),
            Err(_) => toml::Value::String(value.trim().to_string()),
        };
        let mut keys: Vec<&str> = key.trim().split('.').collect();
        let last = keys.pop().filter(|k| !k.is_empty()).ok_or_else(|| format!("--set '{set}': empty key"))?;
        let mut t = &mut *table;
        for k in keys {
            let entry = t.entry(k.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
            t = entry.as_table_mut().ok_or_else(|| format!("--set '{set}': '{k}' is not a table"))?;
        }
        t.insert(last.to_string(), value);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::apply;

    #[test]
    fn a_dotted_key_reaches_into_its_table_and_a_bare_word_is_a_string() {
        let mut t: toml::Table = toml::from_str("[filter]\nshare = 0.2\nkeep = 1\n").unwrap();
        apply(&mut t, &["filter.share=0.05".into(), "name=arc".into(), "a.b.c=[1, 2]".into()]).unwrap();
        assert_eq!(t["filter"]["share"].as_float(), Some(0.05));
        assert_eq!(t["filter"]["keep"].as_integer(), Some(1));
        assert_eq!(t["name"].as_str(), Some("arc"));
        assert_eq!(t["a"]["b"]["c"].as_array().map(|a| a.len()), Some(2));
        assert!(apply(&mut t, &["filter.share.x=1".into()]).unwrap_err().contains("'share' is not a table"));
        assert!(apply(&mut t, &["nokey".into()]).unwrap_err().contains("expected KEY=VALUE"));
    }
}
