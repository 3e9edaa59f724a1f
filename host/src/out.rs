//! Standard output that ends quietly on a broken pipe (`mprd-host status | head -1`): the
//! standard `println!` panics there with a backtrace. `outln!`/`out!` exit the process with
//! status 0 when the reader has gone; `progress!` (for `launch`, which must still stop its
//! nodes) drops the line instead.

use std::io::Write;

/// Writes `args` (and a newline if `newline`) to stdout; false if stdout is gone.
pub fn write(args: std::fmt::Arguments<'_>, newline: bool) -> bool {
    let mut out = std::io::stdout().lock();
    let written = if newline { writeln!(out, "{args}") } else { write!(out, "{args}") };
    written.and_then(|()| out.flush()).is_ok()
}

/// Writes a line, or ends the process quietly if stdout is gone.
macro_rules! outln {
    () => { if !$crate::out::write(format_args!(""), true) { std::process::exit(0) } };
    ($($t:tt)*) => { if !$crate::out::write(format_args!($($t)*), true) { std::process::exit(0) } };
}

/// Writes without a newline, or ends the process quietly if stdout is gone.
macro_rules! out {
    ($($t:tt)*) => { if !$crate::out::write(format_args!($($t)*), false) { std::process::exit(0) } };
}

/// Writes a progress line; a broken pipe drops it (the caller still cleans up).
macro_rules! progress {
    () => { let _ = $crate::out::write(format_args!(""), true); };
    ($($t:tt)*) => { let _ = $crate::out::write(format_args!($($t)*), true); };
}
