//! The override path language of `--set KEY=VALUE` (and plan keys): `a.b.c`, list entries by
//! index (`faults.0.t1`), a `kind` that starts its section afresh.

use super::*;
use crate::error::At;

/// `a.b.c=VALUE`: VALUE is read as a TOML value (number, bool, array, …), else as a string.
/// A list is indexed by a number: `faults.0.t1=2.5`, `faults.0.image_px.1=237` (the entry must
/// exist).
/// Setting a section's `kind` to another kind starts that section afresh (the old kind's keys
/// would not belong to the new one); later `--set`s fill it in.
pub(super) fn apply_override(table: &mut toml::Table, o: &str) -> Result<(), Error> {
    let (key, raw) = o.split_once('=').ok_or_else(|| Error::at(At::Override(o.into()), "expected KEY=VALUE"))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(Error::at(At::Override(o.into()), format!("bad key '{key}'")));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {}", raw.trim())) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.trim().to_string()),
    };
    // Walk to the parent of the last part: table keys, and after a list of tables an index
    // into it (`faults.1.t1`).
    let mut cur = table;
    let mut i = 0;
    while i + 1 < parts.len() {
        let p = parts[i];
        let entry = cur.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Array(a) => {
                let n = a.len();
                if i + 2 >= parts.len() {
                    // The last part indexes a list of values: `faults.0.image_px.1=237`.
                    let at = parts[i + 1].parse::<usize>().ok().filter(|&k| k < n).ok_or_else(|| {
                        Error::at(At::Override(o.into()), format!("`{p}` has {n} entries: give an index below {n}"))
                    })?;
                    if a[at].is_table() {
                        return Err(Error::at(
                            At::Override(o.into()),
                            format!("`{p}.{at}` is a table: set one of its keys"),
                        ));
                    }
                    a[at] = value;
                    return Ok(());
                }
                let at = parts[i + 1].parse::<usize>().map_err(|_| {
                    Error::at(At::Override(o.into()), format!("`{p}` is a list: give an index below {n} after it"))
                })?;
                i += 1;
                let t = a.get_mut(at).ok_or_else(|| {
                    Error::at(At::Override(o.into()), format!("`{p}` has {n} entries, there is no entry {at}"))
                })?;
                t.as_table_mut()
                    .ok_or_else(|| Error::at(At::Override(o.into()), format!("`{p}.{at}` is not a table")))?
            }
            v => v.as_table_mut().ok_or_else(|| Error::at(At::Override(o.into()), format!("`{p}` is not a table")))?,
        };
        i += 1;
    }
    let last = parts[parts.len() - 1];
    if last == "kind" && parts.len() > 1 && cur.get("kind") != Some(&value) {
        cur.clear();
    }
    cur.insert(last.to_string(), value);
    Ok(())
}
