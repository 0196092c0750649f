//! Stopping a vehicle process that a ground station or a test started.

use std::time::Duration;

/// Ends a `sitl-replay` process started by a ground station or a test the way
/// its shutdown handler expects: SIGTERM, so it writes its summary and tlog, then waits up to
/// `wait`. Returns false if it had to be killed.
pub fn terminate(child: &mut std::process::Child, wait: Duration) -> bool {
    let _ = std::process::Command::new("kill").arg("-TERM").arg(child.id().to_string()).status();
    let end = std::time::Instant::now() + wait;
    while std::time::Instant::now() < end {
        if matches!(child.try_wait(), Ok(Some(_))) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    false
}
