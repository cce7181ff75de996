//! The `locus-server` binary: `--listen` takes host names, log lines carry ANSI
//! colours only where asked for (stderr here is a pipe, not a terminal), and `--http`
//! serves the HTTP side. Every run passes `--http` so none binds the default 8080.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};

/// Starts the server (in-memory) with `args`, returns its first log line, and stops it.
fn first_log_line(args: &[&str], env: &[(&str, &str)]) -> String {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_locus-server"));
    cmd.args(args)
        .args(["--data-dir", "none", "--http", "none"])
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
            "--http",
            "none",
        ])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--listen no-such-host.invalid:50051"), "{err}");
}

#[test]
fn a_non_loopback_address_without_tokens_refuses_to_start() {
    let out = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .args([
            "--listen",
            "0.0.0.0:0",
            "--data-dir",
            "none",
            "--http",
            "none",
        ])
        .env("NO_COLOR", "1")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("refusing to serve 0.0.0.0:"), "{err}");
    assert!(err.contains("--allow-unauthenticated"), "{err}");
}

/// Starts the server with `args` (in memory, no HTTP side: nothing written into the
/// source tree, no fixed port) and returns its log lines up to the first that contains
/// `marker` (or all it wrote within 10 s, or until it exited), then stops it.
fn log_until(args: &[&str], marker: &str) -> String {
    let mut child = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .args(args)
        .args(["--data-dir", "none", "--http", "none"])
        .env("NO_COLOR", "1")
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start locus-server");
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut log = String::new();
    while let Ok(line) = rx.recv_timeout(std::time::Duration::from_secs(10)) {
        log.push_str(&line);
        log.push('\n');
        if line.contains(marker) {
            break;
        }
    }
    child.kill().ok();
    child.wait().ok();
    log
}

#[test]
fn allow_unauthenticated_starts_on_any_address_and_warns() {
    let log = log_until(
        &["--listen", "0.0.0.0:0", "--allow-unauthenticated"],
        "WITHOUT authentication",
    );
    assert!(log.contains("WITHOUT authentication"), "{log}");
    assert!(log.contains("locus-server listening"), "{log}");
}

#[test]
fn tokens_in_the_config_let_it_start_on_any_address() {
    let dir = std::env::temp_dir().join(format!("locus-server-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("tokens.toml");
    let hash = locus_server::auth::hash_token("s3cret");
    std::fs::write(
        &config,
        format!("[[auth.tokens]]\nname = \"boss\"\nrole = \"admin\"\nsha256 = \"{hash}\"\n"),
    )
    .unwrap();
    let log = log_until(
        &[
            "--listen",
            "0.0.0.0:0",
            "--config",
            config.to_str().unwrap(),
        ],
        "tokens travel in plaintext",
    );
    assert!(log.contains("locus-server listening"), "{log}");
    assert!(log.contains("tokens=1"), "{log}");
    // No TLS: the tokens would cross the network in plaintext, and it says so.
    assert!(log.contains("tokens travel in plaintext"), "{log}");
}

#[test]
fn hash_token_prints_the_sha256_of_stdin() {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .arg("hash-token")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(b"abc\n").unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    // FIPS 180-2 test vector for "abc".
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    );
}

#[test]
fn http_flag_serves_the_probes_and_a_bad_address_is_an_error() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_locus-server"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--http",
            "127.0.0.1:0",
            "--data-dir",
            "none",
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
            "--data-dir",
            "none",
        ])
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--http no-such-host.invalid:8080"), "{err}");
}
