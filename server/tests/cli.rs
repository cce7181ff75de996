//! The `locus-server` binary: `--listen` takes host names, and log lines carry ANSI
//! colours only where asked for (stderr here is a pipe, not a terminal).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

/// Starts the server (in-memory) with `args`, returns its first log line, and stops it.
fn first_log_line(args: &[&str], env: &[(&str, &str)]) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_locus-server"));
    cmd.args(args)
        .args(["--data-dir", "none"])
        .env_remove("NO_COLOR")
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("start locus-server");
    let mut line = String::new();
    BufReader::new(child.stderr.take().unwrap())
        .read_line(&mut line)
        .expect("read the first log line");
    child.kill().ok();
    child.wait().ok();
    line
}

#[test]
fn listen_accepts_a_host_name_and_logs_without_colour_into_a_pipe() {
    let line = first_log_line(&["--listen", "localhost:0"], &[]);
    assert!(line.contains("locus-server listening"), "{line}");
    assert!(line.contains("addr=127.0.0.1:"), "IPv4 first: {line}");
    assert!(!line.contains('\u{1b}'), "ANSI codes in a pipe: {line:?}");
}

#[test]
fn color_flag_and_no_color() {
    let always = first_log_line(&["--listen", "127.0.0.1:0", "--color", "always"], &[]);
    assert!(always.contains('\u{1b}'), "{always:?}");
    let never = first_log_line(
        &["--listen", "127.0.0.1:0", "--color", "never"],
        &[("NO_COLOR", "")],
    );
    assert!(!never.contains('\u{1b}'), "{never:?}");
    let json = first_log_line(&["--listen", "127.0.0.1:0", "--log-format", "json"], &[]);
    assert!(
        json.starts_with('{') && !json.contains('\u{1b}'),
        "{json:?}"
    );
}

#[test]
fn a_listen_address_that_does_not_resolve_is_an_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .args([
            "--listen",
            "no-such-host.invalid:50051",
            "--data-dir",
            "none",
        ])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--listen no-such-host.invalid:50051"), "{err}");
}
