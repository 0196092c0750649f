//! The ground station's last act when it panics in flight: a HOLD to the vehicle it had taken
//! control of, so that a bug of the station's does not leave the vehicle in OFFBOARD with the
//! stream gone until the vehicle's own failsafe acts (PX4's may be to land where it is).
//!
//! The hold is sent from the panic hook, before the default hook prints anything: symbolising
//! a backtrace (`RUST_BACKTRACE=1`) takes longer than PX4's 1 s offboard-loss timeout, and the
//! stack has not unwound yet. [`install`] puts the hook in place (`main` does); while a
//! [`Guard`] from [`hold_on_panic`] lives, a panic on the thread that made it sends the hold.
//! A panic on another thread (the planner's) is the session's to handle: it sees the failed
//! job and holds the normal way. The hold goes to the address the vehicle had when the station
//! took control; after a link loss and a new discovery elsewhere the flight is over anyway
//! (never resumed), and the session's own hold has gone to the new address.

use std::sync::Mutex;
use std::thread::ThreadId;

/// Sends the hold; whether it left this machine.
pub type SendHold = Box<dyn Fn() -> bool + Send + Sync>;

static PENDING: Mutex<Option<(ThreadId, SendHold)>> = Mutex::new(None);

/// Wraps the current panic hook: a pending hold goes out first.
pub fn install() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        fire();
        default(info);
    }));
}

/// Keeps `send` ready for a panic on this thread until the guard is dropped. `None` (a link
/// where nothing can be sent without the async runtime) says so at the panic instead.
pub fn hold_on_panic(send: Option<SendHold>) -> Guard {
    let send = send.unwrap_or_else(|| Box::new(|| false));
    *PENDING.lock().unwrap_or_else(|e| e.into_inner()) = Some((std::thread::current().id(), send));
    Guard(())
}

/// See [`hold_on_panic`].
#[must_use = "the hold is pending only while the guard lives"]
pub struct Guard(());

impl Drop for Guard {
    fn drop(&mut self) {
        *PENDING.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }
}

fn fire() {
    // try_lock: a panic while the lock is held (in this module) must not deadlock the hook.
    let Ok(mut pending) = PENDING.try_lock() else { return };
    if !pending.as_ref().is_some_and(|(id, _)| *id == std::thread::current().id()) {
        return;
    }
    let Some((_, send)) = pending.take() else { return };
    drop(pending);
    // Three tries: one datagram may be lost, and the vehicle answers a resend alike.
    let sent = (0..3).filter(|_| send()).count() > 0;
    if sent {
        eprintln!(
            "error: laplass-gcs failed (a bug, described below): setpoints stopped, HOLD commanded (not confirmed: \
             check the vehicle and take over if it is not holding)"
        );
    } else {
        eprintln!(
            "error: laplass-gcs failed (a bug, described below): setpoints stopped and no HOLD could be sent over this \
             link: the vehicle's offboard-loss failsafe is in charge; take over"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;

    /// The hook fires only for the guard's thread and only while the guard lives. One test
    /// for all of it: the hook and the pending hold are process-wide.
    #[test]
    fn a_pending_hold_is_sent_once_from_a_panic_on_its_thread_only() {
        install();
        let sends = Arc::new(AtomicUsize::new(0));
        let counter = sends.clone();
        let guard = hold_on_panic(Some(Box::new(move || {
            counter.fetch_add(1, Ordering::SeqCst);
            true
        })));
        // Another thread's panic leaves it pending.
        assert!(std::thread::spawn(|| panic!("a panic on another thread")).join().is_err());
        assert_eq!(sends.load(Ordering::SeqCst), 0);
        // This thread's panic sends it (three tries), once.
        assert!(std::panic::catch_unwind(|| panic!("a panic on the guard's thread")).is_err());
        assert_eq!(sends.load(Ordering::SeqCst), 3);
        assert!(std::panic::catch_unwind(|| panic!("a second panic")).is_err());
        assert_eq!(sends.load(Ordering::SeqCst), 3);
        drop(guard);
        // After the guard: nothing pending.
        let counter = sends.clone();
        drop(hold_on_panic(Some(Box::new(move || {
            counter.fetch_add(1, Ordering::SeqCst);
            true
        }))));
        assert!(std::panic::catch_unwind(|| panic!("a panic after the guard")).is_err());
        assert_eq!(sends.load(Ordering::SeqCst), 3);
    }
}
