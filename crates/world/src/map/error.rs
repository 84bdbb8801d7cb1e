//! Errors of map loading: every one names the file, the place in it and the problem.

use std::fmt;

/// A problem found while reading or checking an OpenDRIVE file.
#[derive(Debug, Clone, PartialEq)]
pub struct MapError {
    /// The file (or the name given to an in-memory text).
    pub file: String,
    /// 1-based line of the element, when known.
    pub line: Option<u32>,
    /// The element concerned, e.g. `road 12 / planView / geometry`.
    pub element: String,
    /// What is wrong.
    pub problem: String,
}

impl MapError {
    pub fn new(
        file: &str,
        line: Option<u32>,
        element: impl Into<String>,
        problem: impl Into<String>,
    ) -> Self {
        MapError {
            file: file.to_string(),
            line,
            element: element.into(),
            problem: problem.into(),
        }
    }
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{}: ", self.file, line)?,
            None => write!(f, "{}: ", self.file)?,
        }
        if self.element.is_empty() {
            write!(f, "{}", self.problem)
        } else {
            write!(f, "{}: {}", self.element, self.problem)
        }
    }
}

impl std::error::Error for MapError {}
