//! Loading: a built-in name or a file, its TOML tree, overrides applied, typed and validated.

use super::*;

/// Load a scenario by built-in name or file path (a path is anything with a `/` or a `.toml`
/// suffix, or an existing file), apply `KEY=VALUE` overrides, and validate.
pub fn load(spec: &str, overrides: &[String]) -> Result<Scenario, Error> {
    let base = ScenarioTree::read(spec)?;
    base.with(overrides)
}

/// A scenario's TOML tree before overrides: read once, then [`ScenarioTree::with`] each set of
/// overrides (what a sweep does for each of its runs).
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioTree {
    origin: String,
    table: toml::Table,
}

impl ScenarioTree {
    /// A built-in name or a file (see [`load`]).
    pub fn read(spec: &str) -> Result<Self, Error> {
        if spec.ends_with(".toml") || spec.contains('/') || Path::new(spec).is_file() {
            let text = std::fs::read_to_string(spec)
                .map_err(|e| Error::input(format!("scenario file {spec}: {}", crate::io_reason(&e))))?;
            let table: toml::Table = toml::from_str(&text).map_err(|e| toml_error(spec, &text, &e))?;
            Ok(ScenarioTree { origin: spec.to_string(), table })
        } else {
            let sc = builtin(spec)?;
            let table = toml::Table::try_from(&sc).map_err(|e| Error::input(format!("scenario {spec}: {e}")))?;
            Ok(ScenarioTree { origin: format!("scenario {spec}"), table })
        }
    }

    /// The scenario with `KEY=VALUE` overrides applied, validated.
    pub fn with(&self, overrides: &[String]) -> Result<Scenario, Error> {
        from_table(&self.origin, self.table.clone(), overrides)
    }
}

/// Parse TOML text as a scenario (for tests and library users).
pub fn from_toml(origin: &str, text: &str) -> Result<Scenario, Error> {
    let table: toml::Table = toml::from_str(text).map_err(|e| toml_error(origin, text, &e))?;
    from_table(origin, table, &[])
}

pub(super) fn first_line(s: &str) -> String {
    s.lines().next().unwrap_or("").trim().to_string()
}

pub(super) fn toml_error(origin: &str, text: &str, e: &toml::de::Error) -> Error {
    let line = e.span().map(|s| text[..s.start.min(text.len())].lines().count().max(1));
    let msg = e.message().lines().next().unwrap_or("invalid TOML").trim();
    match line {
        Some(l) => Error::input(format!("{origin}: line {l}: {msg}")),
        None => Error::input(format!("{origin}: {msg}")),
    }
}

pub(super) fn from_table(origin: &str, mut table: toml::Table, overrides: &[String]) -> Result<Scenario, Error> {
    for o in overrides {
        apply_override(&mut table, o)?;
    }
    let sc: Scenario = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
        let path = e.path().to_string();
        let inner = first_line(&e.into_inner().to_string());
        // A kinded section's message starts with the key inside the section: join the paths.
        let (path, inner) = match inner.strip_prefix('`').and_then(|r| r.split_once("`: ")) {
            Some((key, rest)) if path != "." && !path.is_empty() => (format!("{path}.{key}"), rest.to_string()),
            _ => (path, inner),
        };
        if path == "." || path.is_empty() {
            Error::input(format!("{origin}: {inner}"))
        } else {
            Error::key(origin, path, inner)
        }
    })?;
    sc.validate().map_err(|m| invalid(origin, &m))?;
    Ok(sc)
}

/// A message of [`Scenario::validate`] as an error at its key: its messages start with
/// ``key `PATH`: `` when one key is at fault.
pub(super) fn invalid(origin: &str, message: &str) -> Error {
    match message.strip_prefix("key `").and_then(|r| r.split_once("`: ")) {
        Some((key, what)) => Error::key(origin, key, what),
        None => Error::input(format!("{origin}: {message}")),
    }
}
