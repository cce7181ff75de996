//! `locus load` and `locus sim` against a real TLS server with tokens (a CA made at
//! test time with rcgen): they take --ca, --client-cert/--client-key and --token like
//! every other command, and use them for every connection they open.

use locus_server::auth::{AuthConfig, Role, TokenEntry, hash_token};
use locus_server::config::ServerConfig;
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
use serde_json::Value;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tokio::sync::oneshot;

const ADMIN_TOKEN: &str = "cli-tls-admin-secret";
const OBSERVER_TOKEN: &str = "cli-tls-observer-secret";

struct Server {
    addr: SocketAddr,
    _stop: oneshot::Sender<()>,
}

/// A fresh directory for the PEM files of one test.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("locus-cli-tls-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// A CA (written to `ca.crt`) and a certificate it signs for `names`.
fn issue(dir: &Path, names: &[&str], leaf: &str) -> (PathBuf, PathBuf, PathBuf) {
    let mut params = CertificateParams::new(Vec::<String>::new()).expect("params");
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params
        .distinguished_name
        .push(DnType::CommonName, format!("{leaf} CA"));
    let issuer = CertifiedIssuer::self_signed(params, KeyPair::generate().expect("key"))
        .expect("self-signed CA");
    let ca = dir.join(format!("{leaf}-ca.crt"));
    std::fs::write(&ca, issuer.pem()).expect("write CA");
    let mut params =
        CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            .expect("params");
    params.distinguished_name.push(DnType::CommonName, leaf);
    let key = KeyPair::generate().expect("key");
    let cert = params.signed_by(&key, &issuer).expect("sign");
    let (crt, pem) = (
        dir.join(format!("{leaf}.crt")),
        dir.join(format!("{leaf}.key")),
    );
    std::fs::write(&crt, cert.pem()).expect("write cert");
    std::fs::write(&pem, key.serialize_pem()).expect("write key");
    (ca, crt, pem)
}

/// A TLS server on 127.0.0.1:0 (certificate for localhost and 127.0.0.1) with an
/// admin and an observer token; mutual TLS with `client_ca`.
async fn tls_server(dir: &Path, client_ca: Option<PathBuf>) -> (Server, PathBuf) {
    let (ca, cert, key) = issue(dir, &["localhost", "127.0.0.1"], "server");
    let mut config = ServerConfig::default();
    config.tls.cert = Some(cert);
    config.tls.key = Some(key);
    config.tls.client_ca = client_ca;
    let entry = |name: &str, role, token: &str| TokenEntry {
        name: name.into(),
        role,
        sha256: hash_token(token),
        field: None,
        robots: Vec::new(),
    };
    config.auth = AuthConfig {
        allow_unauthenticated: false,
        tokens: vec![
            entry("coach", Role::Admin, ADMIN_TOKEN),
            entry("screen", Role::Observer, OBSERVER_TOKEN),
        ],
    };
    config.validate().expect("valid config");
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    tokio::spawn(locus_server::run(listener, config, async move {
        let _ = rx.await;
    }));
    (Server { addr, _stop: tx }, ca)
}

/// Runs `locus ARGS` off the async workers, without a token from the environment.
async fn locus(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_locus"))
            .args(&args)
            .env_remove("RUST_LOG")
            .env_remove("LOCUS_TOKEN")
            .output()
            .expect("run locus")
    })
    .await
    .unwrap()
}

fn args(parts: &[&str]) -> Vec<String> {
    parts.iter().map(|s| s.to_string()).collect()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> Value {
    serde_json::from_str(&String::from_utf8_lossy(&o.stdout))
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stdout)))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_runs_over_tls_with_a_token_and_fails_cleanly_without_one() {
    let dir = temp_dir("load");
    let (s, ca) = tls_server(&dir, None).await;
    let url = format!("https://localhost:{}", s.addr.port());
    let ca = ca.display().to_string();
    let load = [
        "load",
        "--server",
        &url,
        "--ca",
        &ca,
        "--fields",
        "2",
        "--robots-per-field",
        "2",
        "--connections",
        "2",
        "--rate",
        "20",
        "--duration",
        "1",
        "--json",
    ];
    let o = locus(args(&[&load[..], &["--token", ADMIN_TOKEN]].concat())).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let r = json(&o);
    assert_eq!(r["robots"], 4, "{r}");
    assert_eq!(r["errors"], 0, "{r}");
    assert_eq!(r["robots_failed"], 0, "{r}");
    assert!(r["frames"].as_u64().unwrap() >= 4, "{r}");

    // No token: the server answers UNAUTHENTICATED (exit 3), so the token above was
    // really sent; an observer token may not create fields (PERMISSION_DENIED).
    let o = locus(args(&load)).await;
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("UNAUTHENTICATED"), "{}", stderr(&o));
    let o = locus(args(&[&load[..], &["--token", OBSERVER_TOKEN]].concat())).await;
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("PERMISSION_DENIED"), "{}", stderr(&o));
    // The token from LOCUS_TOKEN works as well as --token.
    let o = tokio::task::spawn_blocking({
        let load = args(&load);
        move || {
            Command::new(env!("CARGO_BIN_EXE_locus"))
                .args(&load)
                .env_remove("RUST_LOG")
                .env("LOCUS_TOKEN", ADMIN_TOKEN)
                .output()
                .unwrap()
        }
    })
    .await
    .unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // Without --ca the server's certificate cannot be verified: no connection (exit 4).
    let without_ca: Vec<&str> = load
        .iter()
        .copied()
        .filter(|a| *a != "--ca" && *a != ca.as_str())
        .collect();
    let o = locus(args(&[&without_ca[..], &["--token", ADMIN_TOKEN]].concat())).await;
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_runs_over_mutual_tls_with_a_token() {
    let dir = temp_dir("sim");
    // The robots' CA signs the client certificate; the server requires one.
    let (robots_ca, client_cert, client_key) = issue(&dir, &["robot-1"], "robot-1");
    let (s, ca) = tls_server(&dir, Some(robots_ca)).await;
    let url = format!("https://127.0.0.1:{}", s.addr.port());
    let (ca, cert, key) = (
        ca.display().to_string(),
        client_cert.display().to_string(),
        client_key.display().to_string(),
    );
    let sim = [
        "sim",
        "experiment-a",
        "--duration",
        "0.5",
        "--server",
        &url,
        "--ca",
        &ca,
        "--token",
        ADMIN_TOKEN,
        "--run-tag",
        "tls",
        "--json",
    ];
    let o = locus(args(
        &[&sim[..], &["--client-cert", &cert, "--client-key", &key]].concat(),
    ))
    .await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let r = json(&o);
    let robots = r["robots"].as_array().expect("robots");
    assert!(!robots.is_empty(), "{r}");
    assert!(r["frames"].as_u64().unwrap() > 0, "{r}");
    for robot in robots {
        assert!(
            robot["pose_rmse_m"].as_f64().unwrap().is_finite(),
            "{robot}"
        );
    }
    // Without the client certificate the server does not answer (exit 4 or a
    // transport error), and with a half of it the command refuses to start (exit 2).
    let o = locus(args(&sim)).await;
    assert_ne!(o.status.code(), Some(0), "{}", stderr(&o));
    let o = locus(args(&[&sim[..], &["--client-cert", &cert]].concat())).await;
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
