//! Errors of preset loading and validation. Every message names the file (or built-in
//! preset), the field as a dotted path into the `.weather.ron` file, and the problem.

use std::fmt;
use std::path::PathBuf;

use ron::error::{Error as RonError, SpannedError};

use super::preset::section_path;

/// Why a preset could not be loaded or is not acceptable.
#[derive(Debug, thiserror::Error)]
pub enum PresetError {
    /// The file could not be read.
    #[error("{path}: cannot read preset: {source}", path = path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not valid RON, or a value has the wrong type.
    #[error("{source_name}:{line}:{column}: {message}")]
    Syntax {
        /// File name (or `builtin:NAME`).
        source_name: String,
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column of the offending text.
        column: usize,
        /// What is wrong.
        message: String,
    },
    /// A key that no preset section has (presets deny unknown keys so typos are caught).
    #[error("{source_name}:{line}:{column}: unknown key `{field}`; expected one of {}", ListOf(expected))]
    UnknownField {
        /// File name (or `builtin:NAME`).
        source_name: String,
        /// 1-based line of the key.
        line: usize,
        /// 1-based column of the key.
        column: usize,
        /// Dotted path of the unknown key, e.g. `material.stifness`.
        field: String,
        /// The keys that section accepts.
        expected: Vec<String>,
    },
    /// A required key is absent.
    #[error("{source_name}:{line}:{column}: missing key `{field}`")]
    MissingField {
        /// File name (or `builtin:NAME`).
        source_name: String,
        /// 1-based line where the section ends.
        line: usize,
        /// 1-based column where the section ends.
        column: usize,
        /// Dotted path of the missing key.
        field: String,
    },
    /// A value outside its allowed range.
    #[error("{source_name}: `{field}` = {value} is out of range: must be {allowed}")]
    OutOfRange {
        /// File name, or `preset NAME` when validating a preset built in code.
        source_name: String,
        /// Dotted path of the field, e.g. `material.poisson_ratio`.
        field: String,
        /// The offending value as written.
        value: String,
        /// The allowed range, e.g. `in [0, 0.5)`.
        allowed: String,
    },
    /// A value that is invalid for a reason other than its range.
    #[error("{source_name}: `{field}`: {problem}")]
    Invalid {
        /// File name, or `preset NAME`.
        source_name: String,
        /// Dotted path of the field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// No built-in preset has this name.
    #[error("unknown effect preset `{name}`; known presets: {}", known.join(", "))]
    UnknownPreset {
        /// The requested name.
        name: String,
        /// The built-in names.
        known: Vec<String>,
    },
}

impl PresetError {
    /// Translates a RON error into a precise preset error, mapping Rust struct names to the
    /// dotted key paths a user sees in the file.
    pub(crate) fn from_ron(err: SpannedError, source_name: &str) -> Self {
        let source_name = source_name.to_owned();
        let line = err.span.start.line;
        let column = err.span.start.col;
        match err.code {
            RonError::NoSuchStructField { expected, found, outer } => PresetError::UnknownField {
                source_name,
                line,
                column,
                field: dotted(outer.as_deref(), &found),
                expected: expected.iter().map(|s| (*s).to_owned()).collect(),
            },
            RonError::MissingStructField { field, outer } => {
                PresetError::MissingField { source_name, line, column, field: dotted(outer.as_deref(), field) }
            }
            RonError::DuplicateStructField { field, outer } => PresetError::Syntax {
                source_name,
                line,
                column,
                message: format!("duplicate key `{}`", dotted(outer.as_deref(), field)),
            },
            RonError::NoSuchEnumVariant { expected, found, .. } => PresetError::Syntax {
                source_name,
                line,
                column,
                message: format!("unknown value `{found}`; expected one of {}", ListOf(expected)),
            },
            other => PresetError::Syntax { source_name, line, column, message: other.to_string() },
        }
    }
}

/// `section.key`, where the section is looked up from the Rust struct name RON reports.
fn dotted(outer: Option<&str>, key: &str) -> String {
    match outer.map(|name| section_path(name).unwrap_or(name)) {
        Some(section) if !section.is_empty() => format!("{section}.{key}"),
        _ => key.to_owned(),
    }
}

/// Formats a list of names as "`a`, `b`, `c`".
struct ListOf<'a, S: AsRef<str>>(&'a [S]);

impl<S: AsRef<str>> fmt::Display for ListOf<'_, S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, name) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "`{}`", name.as_ref())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_struct_names_map_to_dotted_keys() {
        assert_eq!(dotted(Some("ActiveAppearance"), "opacity"), "appearance.active.opacity");
        assert_eq!(dotted(Some("EffectPreset"), "nmae"), "nmae");
        assert_eq!(dotted(None, "x"), "x");
        assert_eq!(dotted(Some("Unlisted"), "x"), "Unlisted.x");
    }

    #[test]
    fn list_of_names_is_backquoted_and_comma_separated() {
        assert_eq!(ListOf(&["a", "b"]).to_string(), "`a`, `b`");
    }
}
