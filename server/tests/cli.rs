//! The `locus-server` binary: `--listen` takes host names, log lines carry ANSI
//! colours only where asked for (stderr here is a pipe, not a terminal), and `--http`
//! serves the HTTP side. Every run passes `--http` so none binds the default 8080.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};

/// Starts the server with `args`, returns its first log line, and stops it.
fn first_log_line(args: &[&str], env: &[(&str, &str)]) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_locus-server"));
    cmd.args(args)
        .args(["--http", "none"])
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
        .args(["--listen", "no-such-host.invalid:50051", "--http", "none"])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--listen no-such-host.invalid:50051"), "{err}");
}

#[test]
fn http_flag_serves_the_probes_and_a_bad_address_is_an_error() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--http",
            "127.0.0.1:0",
            "--color",
            "never",
        ])
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start locus-server");
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let line = lines
        .by_ref()
        .map_while(Result::ok)
        .find(|l| l.contains("HTTP monitor and metrics listening"))
        .expect("the HTTP side's log line");
    let addr = line
        .split("addr=")
        .nth(1)
        .and_then(|a| a.split_whitespace().next())
        .expect("addr= in the log line")
        .to_string();
    let mut stream = std::net::TcpStream::connect(&addr).expect("connect to the HTTP side");
    stream
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .unwrap();
    let mut answer = String::new();
    stream.read_to_string(&mut answer).unwrap();
    child.kill().ok();
    child.wait().ok();
    assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
    assert!(answer.ends_with("ok\n"), "{answer}");

    let out = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--http",
            "no-such-host.invalid:8080",
        ])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--http no-such-host.invalid:8080"), "{err}");
}
