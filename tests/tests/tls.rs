//! TLS end to end: a real server with a certificate from a CA made at test time
//! (rcgen), clients that verify it, mutual TLS, and no silent plaintext fallback.

use locus_client::{ClientError, ConnectOptions, LocusClient};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

const TIMEOUT: Duration = Duration::from_secs(5);

/// A fresh directory for one test's PEM files.
fn temp_dir() -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "locus-tls-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// A CA that can sign leaf certificates into files.
struct Ca {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

impl Ca {
    fn new(name: &str) -> Self {
        let mut params = CertificateParams::new(Vec::<String>::new()).expect("params");
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(DnType::CommonName, name);
        let key = KeyPair::generate().expect("key");
        Self {
            issuer: CertifiedIssuer::self_signed(params, key).expect("self-signed CA"),
        }
    }

    /// Writes `NAME-ca.crt` and returns its path.
    fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(format!("{name}-ca.crt"));
        std::fs::write(&path, self.issuer.pem()).expect("write CA");
        path
    }

    /// Signs a leaf for `names` (DNS names or IP addresses); writes NAME.crt, NAME.key.
    fn leaf(&self, dir: &Path, name: &str, names: &[&str]) -> (PathBuf, PathBuf) {
        let mut params =
            CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>())
                .expect("params");
        params.distinguished_name.push(DnType::CommonName, name);
        let key = KeyPair::generate().expect("key");
        let cert = params.signed_by(&key, &self.issuer).expect("sign leaf");
        let (crt, pem_key) = (
            dir.join(format!("{name}.crt")),
            dir.join(format!("{name}.key")),
        );
        std::fs::write(&crt, cert.pem()).expect("write cert");
        std::fs::write(&pem_key, key.serialize_pem()).expect("write key");
        (crt, pem_key)
    }
}

/// A server with a certificate for localhost and 127.0.0.1 from `ca`; mutual TLS when
/// `client_ca` is given.
async fn tls_server(ca: &Ca, dir: &Path, client_ca: Option<PathBuf>) -> TestServer {
    let (cert, key) = ca.leaf(dir, "server", &["localhost", "127.0.0.1"]);
    let mut config = ServerConfig::default();
    config.tls.cert = Some(cert);
    config.tls.key = Some(key);
    config.tls.client_ca = client_ca;
    TestServer::start(config).await
}

fn options(url: String, ca: Option<PathBuf>) -> ConnectOptions {
    ConnectOptions {
        ca,
        token: None,
        ..ConnectOptions::new(&url, TIMEOUT)
    }
}

/// What a client refused by the TLS layer sees: a failed connection, or (TLS 1.3
/// sends the server's verdict on the client certificate after the client's handshake
/// is done) a first call that fails in the transport, never an answer.
fn refused_by_tls(e: &ClientError) -> bool {
    e.is_connection_failure()
        || matches!(e, ClientError::Status(s) if s.code() == tonic::Code::Unknown
            && s.message().contains("transport error"))
}

/// Connects and makes one call; the error of whichever failed.
async fn list(opts: &ConnectOptions) -> Result<usize, ClientError> {
    let mut client = opts.connect().await?;
    Ok(client.list_fields().await?.len())
}

fn all_messages(e: &ClientError) -> String {
    let mut out = e.to_string();
    let mut cur = std::error::Error::source(e);
    while let Some(s) = cur {
        out.push_str(" / ");
        out.push_str(&s.to_string());
        cur = s.source();
    }
    out
}

#[tokio::test]
async fn tls_with_the_ca_works_by_ip_and_by_name() {
    let dir = temp_dir();
    let ca = Ca::new("Locus test CA");
    let ca_file = ca.write(&dir, "test");
    let server = tls_server(&ca, &dir, None).await;
    let port = server.addr.port();
    for host in ["127.0.0.1", "localhost"] {
        let opts = options(format!("https://{host}:{port}"), Some(ca_file.clone()));
        assert_eq!(list(&opts).await.expect("TLS call"), 1, "via {host}");
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn tls_without_or_with_the_wrong_ca_fails_cleanly() {
    let dir = temp_dir();
    let ca = Ca::new("Locus test CA");
    let other = Ca::new("Some other CA").write(&dir, "other");
    let server = tls_server(&ca, &dir, None).await;
    let url = format!("https://127.0.0.1:{}", server.addr.port());
    for ca_file in [None, Some(other)] {
        let e = list(&options(url.clone(), ca_file.clone()))
            .await
            .expect_err("an unverifiable server must be refused");
        assert!(e.is_connection_failure(), "{ca_file:?}: {e}");
        let text = all_messages(&e);
        assert!(
            text.contains("certificate") || text.contains("UnknownIssuer"),
            "{ca_file:?}: {text}"
        );
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn mutual_tls_refuses_clients_without_a_signed_certificate() {
    let dir = temp_dir();
    let ca = Ca::new("Locus test CA");
    let ca_file = ca.write(&dir, "server");
    let client_ca = Ca::new("Locus robots CA");
    let client_ca_file = client_ca.write(&dir, "robots");
    let server = tls_server(&ca, &dir, Some(client_ca_file)).await;
    let url = format!("https://127.0.0.1:{}", server.addr.port());

    // No client certificate: the handshake (or the first call on it) fails; no answer.
    let e = list(&options(url.clone(), Some(ca_file.clone())))
        .await
        .expect_err("no client certificate");
    assert!(refused_by_tls(&e), "{}", all_messages(&e));
    eprintln!("no client certificate: {}", all_messages(&e));

    // A certificate from another CA: refused too.
    let (cert, key) = Ca::new("Intruder CA").leaf(&dir, "intruder", &["intruder"]);
    let mut opts = options(url.clone(), Some(ca_file.clone()));
    opts.client_cert = Some(cert);
    opts.client_key = Some(key);
    let e = list(&opts).await.expect_err("foreign client certificate");
    assert!(refused_by_tls(&e), "{}", all_messages(&e));

    // A certificate the robots CA signed: served.
    let (cert, key) = client_ca.leaf(&dir, "robot-1", &["robot-1"]);
    opts.client_cert = Some(cert);
    opts.client_key = Some(key);
    assert_eq!(list(&opts).await.expect("mTLS call"), 1);
    server.stop().await.unwrap();
}

#[tokio::test]
async fn no_silent_fallback_between_tls_and_plaintext() {
    let dir = temp_dir();
    let ca = Ca::new("Locus test CA");
    let ca_file = ca.write(&dir, "test");

    // https:// to a plaintext server fails instead of speaking plaintext.
    let plain = TestServer::start(ServerConfig::default()).await;
    let port = plain.addr.port();
    let e = list(&options(
        format!("https://127.0.0.1:{port}"),
        Some(ca_file.clone()),
    ))
    .await
    .expect_err("https:// to a plaintext server");
    assert!(e.is_connection_failure(), "{}", all_messages(&e));
    // The same server over http:// works, so the failure above was the TLS.
    let mut c = LocusClient::connect(&format!("http://127.0.0.1:{port}"), TIMEOUT)
        .await
        .unwrap();
    assert_eq!(c.list_fields().await.unwrap().len(), 1);
    // TLS options with an http:// URL are refused, not ignored.
    let e = options(format!("http://127.0.0.1:{port}"), Some(ca_file.clone()))
        .connect()
        .await
        .expect_err("--ca with http://");
    assert!(matches!(e, ClientError::Tls(_)) && e.is_usage(), "{e}");
    plain.stop().await.unwrap();

    // http:// (and a bare HOST:PORT) to a TLS server gets no answer either.
    let tls = tls_server(&ca, &dir, None).await;
    for url in [
        format!("http://127.0.0.1:{}", tls.addr.port()),
        format!("127.0.0.1:{}", tls.addr.port()),
    ] {
        let e = list(&options(url.clone(), None))
            .await
            .expect_err("plaintext to a TLS server");
        assert!(
            matches!(e, ClientError::Status(_)) || e.is_connection_failure(),
            "{url}: {e}"
        );
    }
    tls.stop().await.unwrap();
}
