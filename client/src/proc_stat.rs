//! A server process's CPU time, read from Linux `/proc`, for the load generator's CPU
//! time per frame; and the process listening on a loopback port. Elsewhere (or without
//! permission) both are None and the load report leaves the figure out.

use std::time::Duration;

/// `/proc/<pid>/stat` counts in USER_HZ, which the kernel ABI fixes at 100 per second.
const USER_HZ: f64 = 100.0;

/// User plus system CPU time of process `pid` so far (all its threads).
pub fn cpu_time(pid: u32) -> Option<Duration> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After the name: state is field 3, utime 14, stime 15.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some(Duration::from_secs_f64((utime + stime) / USER_HZ))
}

/// Resident memory of process `pid` now, KiB (`VmRSS` of `/proc/<pid>/status`).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The process listening on the TCP port of `url` (a loopback address): the socket
/// in `/proc/net/tcp{,6}`, then the process holding it among `/proc/*/fd`.
pub fn listening_pid(url: &str) -> Option<u32> {
    let port = url
        .rsplit(':')
        .next()?
        .trim_end_matches('/')
        .parse::<u16>()
        .ok()?;
    let inode = listening_inode(port)?;
    let target = format!("socket:[{inode}]");
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(fds) = std::fs::read_dir(entry.path().join("fd")) else {
            continue;
        };
        for fd in fds.flatten() {
            if std::fs::read_link(fd.path()).is_ok_and(|l| l.to_str() == Some(target.as_str())) {
                return Some(pid);
            }
        }
    }
    None
}

/// The inode of the socket listening (state 0A) on `port`.
fn listening_inode(port: u16) -> Option<String> {
    let hex = format!(":{port:04X}");
    for table in ["/proc/net/tcp", "/proc/net/tcp6"] {
        let Ok(text) = std::fs::read_to_string(table) else {
            continue;
        };
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() > 9 && f[1].ends_with(&hex) && f[3] == "0A" {
                return Some(f[9].to_string());
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_a_cpu_time_and_its_listener_is_found() {
        assert!(cpu_time(std::process::id()).is_some());
        // This test's own heap: a 64 MiB buffer it has written is resident.
        let before = rss_kib(std::process::id()).unwrap();
        let buffer = std::hint::black_box(vec![1u8; 64 << 20]);
        let after = rss_kib(std::process::id()).unwrap();
        // Other test threads may free some memory meanwhile.
        assert!(after >= before + 32 * 1024, "{before} → {after} KiB");
        drop(buffer);
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        assert_eq!(
            listening_pid(&format!("http://127.0.0.1:{port}")),
            Some(std::process::id())
        );
    }
}
