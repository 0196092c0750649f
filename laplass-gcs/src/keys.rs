//! The abort key: in flight, `a` (or Esc) pressed at the terminal aborts like Ctrl-C, so
//! the operator has a one-key stop that does not depend on the terminal's signal keys.
//!
//! A key press reaches the program only when the terminal is out of line mode, so while a
//! [`KeyWatch`] lives stdin is in non-canonical mode without echo, and a thread polls it.
//! Signals stay on (`ISIG`), so Ctrl-C still raises SIGINT, which the session handles. The
//! terminal's settings are restored when the watch is dropped: on every way out of the
//! flight, an error's `?` and a panic's unwinding included (not on SIGKILL, which nothing
//! can catch; `stty sane` or `reset` repairs the terminal then). Questions read whole lines,
//! so the session drops the watch while one is open and starts it again after.
//!
//! Without a terminal on stdin (scripts, `--yes` from a pipe) there is no watch; Ctrl-C
//! or SIGINT remain.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

/// How the prompt and the progress line name the abort keys.
pub const ABORT_KEYS_TEXT: &str = "a or Esc";

/// Whether `byte` read from the terminal is an abort key. Esc also starts the escape
/// sequences of arrow and function keys; those abort too, which errs on the safe side.
pub fn is_abort_key(byte: u8) -> bool {
    matches!(byte, b'a' | b'A' | 0x1b)
}

/// See the module documentation.
pub struct KeyWatch {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    #[cfg(unix)]
    saved: libc::termios,
}

#[cfg(unix)]
impl KeyWatch {
    /// Starts watching stdin when it is a terminal; `on_abort` runs (on the watch's thread)
    /// for each abort key. None when stdin is not a terminal or cannot be set up (then a
    /// warning says so and Ctrl-C is the way to abort).
    pub fn start(on_abort: impl Fn() + Send + 'static) -> Option<KeyWatch> {
        use std::io::IsTerminal;
        if !std::io::stdin().is_terminal() {
            return None;
        }
        let fd = libc::STDIN_FILENO;
        // SAFETY: tcgetattr fills a plain C struct for a valid descriptor; the result is
        // checked before the struct is used.
        let mut saved: libc::termios = unsafe { std::mem::zeroed() };
        if unsafe { libc::tcgetattr(fd, &mut saved) } != 0 {
            tracing::warn!(
                "cannot read the terminal's settings ({}): no abort key, use Ctrl-C",
                std::io::Error::last_os_error()
            );
            return None;
        }
        let mut raw = saved;
        raw.c_lflag &= !(libc::ICANON | libc::ECHO);
        // read() returns after 0.1 s without a key, so the thread sees `stop` in time.
        raw.c_cc[libc::VMIN] = 0;
        raw.c_cc[libc::VTIME] = 1;
        // SAFETY: a valid descriptor and a termios taken from tcgetattr.
        if unsafe { libc::tcsetattr(fd, libc::TCSANOW, &raw) } != 0 {
            tracing::warn!(
                "cannot set up the terminal for the abort key ({}): use Ctrl-C",
                std::io::Error::last_os_error()
            );
            return None;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new().name("abort-key".into()).spawn(move || {
            let mut buf = [0u8; 32];
            while !flag.load(Ordering::SeqCst) {
                // SAFETY: reads at most buf.len() bytes into buf.
                let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
                if n < 0 {
                    if std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                        continue;
                    }
                    break;
                }
                if buf[..n as usize].iter().any(|&b| is_abort_key(b)) {
                    on_abort();
                }
            }
        });
        // Built either way, so that dropping it restores the terminal.
        let mut watch = KeyWatch { stop, thread: None, saved };
        match thread {
            Ok(t) => {
                watch.thread = Some(t);
                Some(watch)
            }
            Err(e) => {
                tracing::warn!("cannot start the abort-key thread ({e}): use Ctrl-C");
                None
            }
        }
    }
}

#[cfg(not(unix))]
impl KeyWatch {
    /// No abort key off Unix (Ctrl-C works everywhere).
    pub fn start(_on_abort: impl Fn() + Send + 'static) -> Option<KeyWatch> {
        None
    }
}

impl Drop for KeyWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        // SAFETY: restores the settings read in `start` on the same descriptor.
        #[cfg(unix)]
        unsafe {
            libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &self.saved);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn abort_keys() {
        assert!(is_abort_key(b'a') && is_abort_key(b'A') && is_abort_key(0x1b));
        assert!(
            !is_abort_key(b'y') && !is_abort_key(b'\n') && !is_abort_key(3),
            "Ctrl-C is the signal's, not the watch's"
        );
    }

    #[test]
    fn no_watch_without_a_terminal() {
        // Under cargo test stdin is not a terminal (or, run by hand, the watch starts and
        // is dropped again, restoring it).
        use std::io::IsTerminal;
        let w = KeyWatch::start(|| {});
        assert_eq!(w.is_some(), std::io::stdin().is_terminal());
    }
}
