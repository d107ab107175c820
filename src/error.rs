//! The program's error: one line of text that says what went wrong and,
//! for user input, what to change.

use std::fmt;

/// `Input`: bad case, mesh or command line; every rank finds it the same
/// way, so all ranks stop cleanly. `Runtime`: a failure during the solve,
/// possibly on one rank only, which aborts the communicator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    Input,
    Runtime,
    /// Stopped on a signal after writing a checkpoint (all ranks agree).
    Interrupted,
    /// The program contradicted itself (a bookkeeping check failed): a
    /// solver failure that no smaller step can cure, reported as one.
    Internal,
}

#[derive(Debug, Clone)]
pub struct Error(pub String, pub ErrorKind);

impl Error {
    pub fn input(msg: impl Into<String>) -> Error {
        Error(msg.into(), ErrorKind::Input)
    }
    pub fn runtime(msg: impl Into<String>) -> Error {
        Error(msg.into(), ErrorKind::Runtime)
    }
    pub fn interrupted(msg: impl Into<String>) -> Error {
        Error(msg.into(), ErrorKind::Interrupted)
    }
    pub fn internal(msg: impl Into<String>) -> Error {
        Error(msg.into(), ErrorKind::Internal)
    }

    /// The same error, said to have happened in `place` ("step 12").
    pub fn at(self, place: impl fmt::Display) -> Error {
        Error(format!("{place}: {}", self.0), self.1)
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// `Display` (the message itself) and `std::error::Error` for an error
/// type that is one message, `T(pub String)`.
macro_rules! message_error {
    ($t:ident) => {
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&self.0)
            }
        }
        impl std::error::Error for $t {}
    };
}
pub(crate) use message_error;

/// `s` cut to at most `n` characters (on a character boundary), with `…`
/// where it was cut: error lines echo input, and input can be huge.
pub fn clip(s: &str, n: usize) -> String {
    match s.char_indices().nth(n) {
        Some((at, _)) => format!("{}…", &s[..at]),
        None => s.to_owned(),
    }
}

/// The longest error line printed: longer ones lose their middle.
pub const MAX_LINE: usize = 300;

/// `line` shortened to [`MAX_LINE`] characters by eliding its middle, so
/// that both the location (start) and the fix (end) survive.
pub fn one_line(line: &str) -> String {
    let flat: String = line.split_whitespace().collect::<Vec<_>>().join(" ");
    let n = flat.chars().count();
    if n <= MAX_LINE {
        return flat;
    }
    let head: String = flat.chars().take(MAX_LINE / 2).collect();
    let tail: String = flat.chars().skip(n - MAX_LINE / 2 + 3).collect();
    format!("{head} … {tail}")
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Error {}

impl From<String> for Error {
    fn from(s: String) -> Self {
        Error::input(s)
    }
}
impl From<&str> for Error {
    fn from(s: &str) -> Self {
        Error::input(s)
    }
}

/// Attach context to any error: `.context("writing summary.json")?`.
pub trait Context<T> {
    fn context(self, what: impl fmt::Display) -> Result<T>;
}

impl<T, E: fmt::Display> Context<T> for std::result::Result<T, E> {
    fn context(self, what: impl fmt::Display) -> Result<T> {
        self.map_err(|e| Error::runtime(format!("{what}: {e}")))
    }
}
