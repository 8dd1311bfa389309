//! Reading a TOML config so that every error names the file, the line and the field.
//!
//! Serde's errors carry a byte span and no key path, and a range check run after parsing carries a
//! key path and no span. This module puts the two together: [`parse`] turns a span into the field
//! it falls in, and [`ConfigFile::invalid`] turns a field's dotted path into its line.

use serde::de::DeserializeOwned;
use std::fmt;
use std::ops::Range;
use thiserror::Error;
use toml_edit::{ImDocument, Item, Table};

/// A config that cannot be used, with where it went wrong.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub struct ConfigError {
    /// The file, or the name of a built-in config.
    pub file: String,
    /// The line, from 1, when the problem has one.
    pub line: Option<usize>,
    /// The field's dotted path (`failsafe.load_stale_s`), when the problem is in one field.
    pub field: Option<String>,
    /// What is wrong, and what is allowed.
    pub problem: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(field) = &self.field {
            write!(f, ": {field}")?;
        }
        write!(f, ": {}", self.problem)
    }
}

/// A config's text, kept to locate fields in it.
pub struct ConfigFile<'a> {
    text: &'a str,
    origin: &'a str,
    document: Option<ImDocument<&'a str>>,
}

impl<'a> ConfigFile<'a> {
    /// The text of `origin` (a path or a built-in's name).
    pub fn new(text: &'a str, origin: &'a str) -> Self {
        Self {
            text,
            origin,
            document: ImDocument::parse(text).ok(),
        }
    }

    /// Deserializes the whole file.
    pub fn parse<T: DeserializeOwned>(&self) -> Result<T, ConfigError> {
        toml::from_str(self.text).map_err(|e| {
            let offset = e.span().map(|s| s.start);
            let field = offset.and_then(|o| self.field_at(o));
            // serde names an unknown or missing field in its message; the span is the table's.
            ConfigError {
                file: self.origin.to_string(),
                line: offset.map(|o| self.line_of(o)),
                field,
                problem: e.message().trim().to_string(),
            }
        })
    }

    /// An error in the field at dotted path `field` (its line, if the file has it; else the line of
    /// the nearest table above it that it has).
    pub fn invalid(&self, field: &str, problem: impl Into<String>) -> ConfigError {
        ConfigError {
            file: self.origin.to_string(),
            line: self.span_of(field).map(|s| self.line_of(s.start)),
            field: Some(field.to_string()),
            problem: problem.into(),
        }
    }

    /// An error in the file as a whole.
    pub fn whole(&self, problem: impl Into<String>) -> ConfigError {
        ConfigError {
            file: self.origin.to_string(),
            line: None,
            field: None,
            problem: problem.into(),
        }
    }

    fn line_of(&self, offset: usize) -> usize {
        1 + self.text[..offset.min(self.text.len())]
            .bytes()
            .filter(|b| *b == b'\n')
            .count()
    }

    /// The span of the key at `path`, or of the deepest table on the path that the file has.
    fn span_of(&self, path: &str) -> Option<Range<usize>> {
        let mut table: &Table = self.document.as_ref()?.as_table();
        let mut found = None;
        for part in path.split('.') {
            let Some((key, item)) = table.get_key_value(part) else {
                break;
            };
            match item {
                Item::Table(t) => {
                    found = t.span().or(key.span()).or(found);
                    table = t;
                }
                _ => return key.span().or(found),
            }
        }
        found
    }

    /// The dotted path of the key whose value holds byte `offset`.
    fn field_at(&self, offset: usize) -> Option<String> {
        fn walk(table: &Table, offset: usize, prefix: &str) -> Option<String> {
            for (key, item) in table.iter() {
                let path = if prefix.is_empty() {
                    key.to_string()
                } else {
                    format!("{prefix}.{key}")
                };
                match item {
                    Item::Table(t) => {
                        if let Some(found) = walk(t, offset, &path) {
                            return Some(found);
                        }
                    }
                    Item::Value(v) => {
                        let key_span = table.key(key).and_then(|k| k.span());
                        let value_span = v.span();
                        let within =
                            |s: Option<Range<usize>>| s.is_some_and(|s| s.contains(&offset));
                        if within(key_span) || within(value_span) {
                            return Some(path);
                        }
                    }
                    _ => {}
                }
            }
            None
        }
        walk(self.document.as_ref()?.as_table(), offset, "")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        rate_hz: f64,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        name: String,
        inner: Inner,
    }

    #[test]
    fn a_value_of_the_wrong_type_names_its_line_and_field() {
        let text = "name = \"x\"\n\n[inner]\nrate_hz = \"fast\"\n";
        let e = ConfigFile::new(text, "a.toml")
            .parse::<Outer>()
            .unwrap_err();
        assert_eq!(e.line, Some(4), "{e}");
        assert_eq!(e.field.as_deref(), Some("inner.rate_hz"), "{e}");
        assert!(
            e.to_string().starts_with("a.toml:4: inner.rate_hz: "),
            "{e}"
        );
    }

    #[test]
    fn an_unknown_field_is_named_with_what_is_allowed() {
        let text = "name = \"x\"\n[inner]\nrate_hz = 1.0\nrate = 2.0\n";
        let e = ConfigFile::new(text, "a.toml")
            .parse::<Outer>()
            .unwrap_err();
        assert!(
            e.problem.contains("`rate`") && e.problem.contains("rate_hz"),
            "{e}"
        );
        assert!(e.line.is_some_and(|l| l >= 2), "{e}");
    }

    #[test]
    fn a_range_error_finds_the_line_of_its_field_or_of_its_table() {
        let text = "name = \"x\"\n[inner]\n\nrate_hz = -1.0\n";
        let file = ConfigFile::new(text, "b.toml");
        let e = file.invalid("inner.rate_hz", "must be positive");
        assert_eq!(e.to_string(), "b.toml:4: inner.rate_hz: must be positive");
        // A field left out (taken at its default) is placed at its table.
        assert_eq!(file.invalid("inner.missing", "x").line, Some(2));
        assert_eq!(file.invalid("nowhere.at_all", "x").line, None);
    }
}
