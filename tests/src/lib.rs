//! Helpers for the end-to-end tests: the real server on 127.0.0.1:0 in this process.

use locus_client::LocusClient;
use locus_server::config::ServerConfig;
use std::net::SocketAddr;
use std::time::Duration;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A running server; `stop` shuts it down gracefully.
pub struct TestServer {
    pub addr: SocketAddr,
    /// The HTTP side's address, for servers started with `start_with_http`.
    pub http_addr: Option<SocketAddr>,
    shutdown: Option<oneshot::Sender<()>>,
    handle: Option<JoinHandle<anyhow::Result<()>>>,
}

impl TestServer {
    /// Starts the server with `config` on an ephemeral loopback port.
    pub async fn start(config: ServerConfig) -> TestServer {
        Self::start_at("127.0.0.1:0".parse().expect("an address"), config).await
    }

    /// Starts the server with `config` on `addr` (e.g. the port of a server stopped
    /// before, to restart it).
    pub async fn start_at(addr: SocketAddr, config: ServerConfig) -> TestServer {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .expect("bind the loopback address");
        let addr = listener.local_addr().expect("local addr");
        let (tx, rx) = oneshot::channel();
        let handle = tokio::spawn(locus_server::run(listener, config, async {
            let _ = rx.await;
        }));
        TestServer {
            addr,
            http_addr: None,
            shutdown: Some(tx),
            handle: Some(handle),
        }
    }

    /// As `start`, with the HTTP side (monitor, metrics, probes) on another ephemeral
    /// loopback port, `http_addr`.
    pub async fn start_with_http(config: ServerConfig) -> TestServer {
        let bind = || tokio::net::TcpListener::bind("127.0.0.1:0");
        let listener = bind().await.expect("bind 127.0.0.1:0");
        let http = bind().await.expect("bind 127.0.0.1:0");
        let addr = listener.local_addr().expect("local addr");
        let http_addr = http.local_addr().expect("local addr");
        let (tx, rx) = oneshot::channel();
        let handle = tokio::spawn(locus_server::run_with_http(listener, http, config, async {
            let _ = rx.await;
        }));
        TestServer {
            addr,
            http_addr: Some(http_addr),
            shutdown: Some(tx),
            handle: Some(handle),
        }
    }

    /// `http://` and the HTTP side's address; panics for a server without one.
    pub fn http_url(&self) -> String {
        format!(
            "http://{}",
            self.http_addr.expect("started with start_with_http")
        )
    }

    /// Signals shutdown without waiting for it (see `stop`).
    pub fn signal_shutdown(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    pub async fn client(&self) -> LocusClient {
        LocusClient::connect(&self.url(), Duration::from_secs(5))
            .await
            .expect("connect to test server")
    }

    /// Signals shutdown and waits for `run` to return.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.handle.take() {
            Some(h) => h.await?,
            None => Ok(()),
        }
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }
}

/// A frame of `robot` on `field` with only odometry (1 cm forward) and capture times
/// 33.3 ms apart, for tests that count or order frames.
pub fn step_frame(field: &str, robot: &str, sequence: u64) -> locus_client::proto::Frame {
    locus_client::proto::Frame {
        field_id: field.into(),
        robot_id: robot.into(),
        sequence,
        capture_time_us: sequence * 33_333,
        odometry: Some(locus_client::proto::Odometry {
            dx: 0.01,
            dy: 0.0,
            dtheta: 0.0,
        }),
        ..Default::default()
    }
}

/// A simulated robot standing still in front of landmarks, for the paper's
/// experiments: the simulator's percept model (`sim::world::percepts`) seeing only
/// the listed landmarks and the ball.
pub mod experiments {
    use locus_client::frames::Pose;
    use locus_client::noise::{ImageNoise, NoiseModel};
    use locus_client::proto;
    use locus_client::sim::world::{View, percepts};
    use locus_field::observation::AiboCamera;
    use rand::Rng;

    /// What one simulated robot looks at.
    #[derive(Debug, Clone)]
    pub struct Viewer {
        pub robot_id: String,
        pub pose: Pose,
        pub flags: Vec<String>,
        pub goals: Vec<String>,
        pub sees_ball: bool,
    }

    /// One noisy frame of `viewer` looking at the ball at (bx, by).
    #[allow(clippy::too_many_arguments)]
    pub fn frame(
        map: &proto::FieldMap,
        viewer: &Viewer,
        field_id: &str,
        sequence: u64,
        capture_time_us: u64,
        ball: (f64, f64),
        odometry: proto::Odometry,
        noise: NoiseModel,
        rng: &mut impl Rng,
    ) -> proto::Frame {
        let img = ImageNoise::new(noise, rng);
        let view = View::Only {
            flags: viewer.flags.clone(),
            goals: viewer.goals.clone(),
            ball: viewer.sees_ball,
        };
        let camera = AiboCamera::ers7();
        let (ball, flags, goals) = percepts(
            map,
            &camera,
            &view,
            &viewer.pose,
            0.0,
            Some(ball),
            &[],
            &img,
            rng,
        );
        proto::Frame {
            field_id: field_id.to_string(),
            robot_id: viewer.robot_id.clone(),
            sequence,
            capture_time_us,
            odometry: Some(odometry),
            ball,
            flags,
            goals,
            ..Default::default()
        }
    }
}

/// A walking robot with a scanning head and the ERS-7 camera, for self-localization
/// tests: the simulator's percept model (`sim::world::percepts`) seeing what is in the
/// camera's field of view and range.
pub mod walker {
    use locus_client::frames::{Pose, odometry_between};
    use locus_client::noise::{ImageNoise, NoiseModel, noisy_odometry};
    use locus_client::proto;
    use locus_client::sim::world::{View, percepts};
    use locus_field::observation::AiboCamera;
    use rand::Rng;

    /// The noisy frame of a robot at `pose` (true) whose head is panned by `pan`,
    /// having moved from `prev` (true) since its last frame.
    #[allow(clippy::too_many_arguments)]
    pub fn frame(
        map: &proto::FieldMap,
        field_id: &str,
        robot_id: &str,
        sequence: u64,
        capture_time_us: u64,
        prev: &Pose,
        pose: &Pose,
        pan: f64,
        ball: Option<(f64, f64)>,
        noise: NoiseModel,
        odometry_known: bool,
        rng: &mut impl Rng,
    ) -> proto::Frame {
        let img = ImageNoise::new(noise, rng);
        let odometry = if odometry_known {
            noisy_odometry(&noise, odometry_between(prev, pose), rng)
        } else {
            proto::Odometry::default()
        };
        let camera = AiboCamera::ers7();
        let (ball, flags, goals) =
            percepts(map, &camera, &View::Camera, pose, pan, ball, &[], &img, rng);
        proto::Frame {
            field_id: field_id.to_string(),
            robot_id: robot_id.to_string(),
            sequence,
            capture_time_us,
            odometry: Some(odometry),
            ball,
            flags,
            goals,
            ..Default::default()
        }
    }
}

/// A fresh directory under the system temp dir, removed on drop (for store tests).
pub struct TempDir(pub std::path::PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        use std::sync::atomic::{AtomicU32, Ordering};
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("locus-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create a temp dir");
        TempDir(dir)
    }

    pub fn path(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A minimal HTTP/1.1 GET for the tests of the HTTP side (one request per connection).
pub mod http {
    use std::net::SocketAddr;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// Status code and body of `GET path` on `addr`.
    pub async fn get(addr: SocketAddr, path: &str) -> std::io::Result<(u16, String)> {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await?;
        // Read until the body is complete: some servers (chromedriver) keep the
        // connection open despite `Connection: close`.
        let mut raw = Vec::new();
        let mut buf = [0u8; 8192];
        loop {
            let n = stream.read(&mut buf).await?;
            raw.extend_from_slice(&buf[..n]);
            if n == 0 || complete(&raw) {
                break;
            }
        }
        let bad = || std::io::Error::new(std::io::ErrorKind::InvalidData, "not an HTTP answer");
        let split = raw
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .ok_or_else(bad)?;
        let head = String::from_utf8_lossy(&raw[..split]).into_owned();
        let body = &raw[split + 4..];
        let code = head
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .ok_or_else(bad)?;
        let chunked = head
            .lines()
            .any(|l| l.eq_ignore_ascii_case("transfer-encoding: chunked"));
        let body = if chunked {
            dechunk(body)
        } else {
            body.to_vec()
        };
        Ok((code, String::from_utf8_lossy(&body).into_owned()))
    }

    /// Whether `raw` holds a whole answer: its Content-Length reached, or the last chunk.
    fn complete(raw: &[u8]) -> bool {
        let Some(split) = raw.windows(4).position(|w| w == b"\r\n\r\n") else {
            return false;
        };
        let head = String::from_utf8_lossy(&raw[..split]).to_ascii_lowercase();
        let body = &raw[split + 4..];
        if let Some(len) = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length:"))
            .and_then(|v| v.trim().parse::<usize>().ok())
        {
            return body.len() >= len;
        }
        head.contains("transfer-encoding: chunked") && body.ends_with(b"0\r\n\r\n")
    }

    /// The body of a chunked transfer encoding.
    fn dechunk(mut rest: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        while let Some(eol) = rest.windows(2).position(|w| w == b"\r\n") {
            let size = String::from_utf8_lossy(&rest[..eol]);
            let Ok(n) = usize::from_str_radix(size.trim(), 16) else {
                break;
            };
            let tail = &rest[eol + 2..];
            if n == 0 || tail.len() < n {
                break;
            }
            out.extend_from_slice(&tail[..n]);
            rest = tail[n..].strip_prefix(b"\r\n").unwrap_or(&tail[n..]);
        }
        out
    }
}

/// `/metrics` read back: the Prometheus text format parsed into samples, for the
/// tests that check what the server counted against what they sent.
pub mod prometheus {
    use std::collections::BTreeMap;
    use std::net::SocketAddr;

    /// One sample of the Prometheus text format: name, labels, value.
    #[derive(Debug)]
    pub struct Sample {
        pub name: String,
        pub labels: BTreeMap<String, String>,
        pub value: f64,
    }

    /// Parses the Prometheus text exposition format (comments skipped).
    pub fn parse(text: &str) -> Vec<Sample> {
        let mut out = Vec::new();
        for line in text.lines() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let (series, value) = line.rsplit_once(' ').expect("sample line has a value");
            let value: f64 = value
                .parse()
                .unwrap_or_else(|_| panic!("value in {line:?}"));
            let (name, labels) = match series.split_once('{') {
                None => (series.to_string(), BTreeMap::new()),
                Some((name, rest)) => {
                    let body = rest.strip_suffix('}').expect("labels end with }");
                    let mut labels = BTreeMap::new();
                    for pair in body.split(',').filter(|p| !p.is_empty()) {
                        let (k, v) = pair.split_once('=').expect("label k=v");
                        labels.insert(k.to_string(), v.trim_matches('"').to_string());
                    }
                    (name.to_string(), labels)
                }
            };
            out.push(Sample {
                name,
                labels,
                value,
            });
        }
        out
    }

    /// The value of the series `name` with exactly these labels; None when absent.
    pub fn value(samples: &[Sample], name: &str, labels: &[(&str, &str)]) -> Option<f64> {
        let want: BTreeMap<String, String> = labels
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        samples
            .iter()
            .find(|s| s.name == name && s.labels == want)
            .map(|s| s.value)
    }

    /// The sum of every series `name` (all label sets).
    pub fn total(samples: &[Sample], name: &str) -> f64 {
        samples
            .iter()
            .filter(|s| s.name == name)
            .map(|s| s.value)
            .sum()
    }

    /// `GET /metrics` on the HTTP side at `addr`, parsed.
    pub async fn scrape(addr: SocketAddr) -> Vec<Sample> {
        let (code, body) = crate::http::get(addr, "/metrics")
            .await
            .expect("GET /metrics");
        assert_eq!(code, 200, "{body}");
        parse(&body)
    }
}
