//! `--sim [LOG_DIR]`: the `sitl-replay` vehicle in closed-loop mode on loopback, placed at
//! the mission's start at rest, so the whole flow runs on one machine.

use anyhow::Context;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Where to find `sitl-replay`: `$LAPLASS_SITL_REPLAY`, else beside this executable (cargo
/// puts both in the same target directory), else on `PATH`.
pub fn sitl_replay_binary() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("LAPLASS_SITL_REPLAY") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("cannot find this executable's directory")?;
    // Test executables live one level further down, in deps/.
    for dir in exe.ancestors().skip(1).take(2) {
        let p = dir.join("sitl-replay");
        if p.is_file() {
            return Ok(p);
        }
    }
    let on_path = std::env::var_os("PATH")
        .and_then(|paths| std::env::split_paths(&paths).map(|d| d.join("sitl-replay")).find(|p| p.is_file()));
    on_path.context("cannot find the sitl-replay binary for --sim; build it with `cargo build -p sitl-replay` (it must sit next to laplass-gcs) or set LAPLASS_SITL_REPLAY")
}

/// The flight to start from: `dir` if given, else the clover flight where the Blackbird
/// flights are (`blackbird::fixtures`), else a synthetic flight (seed 0, as `sitl-replay
/// synth` writes it) written into `scratch`.
pub fn flight_dir(dir: Option<&Path>, scratch: &Path) -> anyhow::Result<PathBuf> {
    if let Some(d) = dir {
        return Ok(d.to_owned());
    }
    if let Some(clover) = blackbird::fixtures::real_flight(blackbird::fixtures::CLOVER) {
        return Ok(clover);
    }
    tracing::info!(
        "no Blackbird clover flight under {}; using a synthetic flight",
        blackbird::fixtures::root().display()
    );
    blackbird::synth::write_synthetic_flight(scratch, 0)
        .with_context(|| format!("cannot write a synthetic flight into {}", scratch.display()))
}

/// A free UDP port on loopback (bound and released; the vehicle sends there).
pub fn free_port() -> anyhow::Result<u16> {
    Ok(UdpSocket::bind("127.0.0.1:0").context("cannot open a UDP socket on loopback")?.local_addr()?.port())
}

/// The running vehicle; stopped (SIGTERM, so it writes its summary) when dropped.
pub struct SimVehicle {
    child: Child,
}

/// Starts the vehicle at `place`, sending to `127.0.0.1:port`, monitoring `mission`'s
/// obstacles and goal (if any: an identification flight has none), writing its summary to `summary` if given. `place` is either a NED
/// position (at rest) or a learned mission's 13-D start state (in flight: the vehicle then
/// holds that state until offboard, see sitl-replay's `--pause-until-offboard`). With
/// `signing_key` the vehicle signs with the ground station's key and checks what it gets.
/// `noise` is the plant's process noise (a multiple of sitl-replay's gusty-indoor level, 0:
/// none) and `seed` its seed.
// One argument per thing the vehicle is told; a struct for one call site buys nothing.
#[allow(clippy::too_many_arguments)]
pub fn start(
    bin: &Path,
    log: &Path,
    port: u16,
    place: &[f64],
    mission: Option<&Path>,
    summary: Option<&Path>,
    signing_key: Option<&Path>,
    noise: f64,
    seed: u64,
    scratch: &Path,
) -> anyhow::Result<SimVehicle> {
    let mut c = Command::new(bin);
    c.arg("--log")
        .arg(log)
        .arg("--connect")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .arg("--sim")
        .arg(format!("--place={}", place.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(",")))
        // The floor well below: the vehicle starts in the air, whatever height the log had.
        .arg("--ground-z=10")
        .arg("--tlog")
        .arg(scratch.join("sitl-replay.tlog"))
        .arg(format!("--noise={noise}"))
        .arg(format!("--seed={seed}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if let Some(m) = mission {
        c.arg("--mission").arg(m);
    }
    if place.len() > 3 {
        c.arg("--pause-until-offboard");
    }
    if let Some(s) = summary {
        c.arg("--summary").arg(s);
    }
    if let Some(k) = signing_key {
        c.arg("--signing-key").arg(k);
    }
    // The vehicle ends with the ground station however that ends, a SIGKILL or an abort
    // included, where no destructor runs: the kernel sends it SIGTERM when its parent dies.
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            c.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    let child = c.spawn().with_context(|| format!("cannot start {}", bin.display()))?;
    tracing::info!("started the simulated vehicle (sitl-replay, pid {}) from {}", child.id(), log.display());
    Ok(SimVehicle { child })
}

impl Drop for SimVehicle {
    fn drop(&mut self) {
        laplass_protocol::process::terminate(&mut self.child, Duration::from_secs(5));
    }
}
