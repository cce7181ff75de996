//! The real `locus replay` binary against real servers on 127.0.0.1:0: a session
//! recorded by a server with `[record]` (two robots seeing the ball and a beacon),
//! then replayed into a fresh server with the same seed — as fast as possible with
//! `--compare` (the printed report: every estimate identical), and at `--speed 4`
//! (`--json`: every frame sent and every estimate identical). The wall time of the
//! paced replay is printed beside the recording's span / 4 as a measurement only.

use locus_client::replay::recording::Recording;
use locus_client::{LocusClient, RobotSpec, proto};
use locus_server::config::ServerConfig;
use serde_json::Value;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

const SEED: u64 = 5;
const ROBOTS: [&str; 2] = ["r1", "r2"];
const FRAMES: u64 = 30;

/// A server on 127.0.0.1:0; `stop` waits until it has shut down (and closed its
/// recording).
struct Server {
    addr: SocketAddr,
    stop: oneshot::Sender<()>,
    run: JoinHandle<anyhow::Result<()>>,
}

impl Server {
    async fn start(config: ServerConfig) -> Server {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, rx) = oneshot::channel::<()>();
        let run = tokio::spawn(locus_server::run(listener, config, async move {
            let _ = rx.await;
        }));
        Server { addr, stop, run }
    }

    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    async fn stop(self) {
        let _ = self.stop.send(());
        self.run.await.unwrap().expect("server ran");
    }
}

/// A fresh directory under the system temp dir.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("locus-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// Frame `k` of robot `i`: a step forward, the ball and a beacon ahead.
fn frame(i: usize, k: u64) -> proto::Frame {
    let wobble = 0.02 * ((k as f64) * 0.7 + i as f64).sin();
    proto::Frame {
        field_id: "default".into(),
        robot_id: ROBOTS[i].into(),
        sequence: k,
        capture_time_us: k * 33_333,
        odometry: Some(proto::Odometry {
            dx: 0.01,
            dy: 0.0,
            dtheta: 0.0,
        }),
        ball: Some(proto::BallPercept {
            bearing: 0.1 + wobble,
            distance: 1.2 - 0.01 * k as f64,
            distance_from_width: false,
        }),
        flags: vec![proto::FlagPercept {
            landmark_id: "sky-blue-over-pink".into(),
            left_bearing: 0.62 + wobble,
            right_bearing: 0.58 + wobble,
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// Records two robots' frames (a little apart in time, so the recording has a span)
/// and returns the recording's files.
async fn record(dir: &Path) -> Vec<PathBuf> {
    let mut config = ServerConfig {
        seed: SEED,
        ..ServerConfig::default()
    };
    config.record.dir = dir.display().to_string();
    let server = Server::start(config).await;
    let mut c = LocusClient::connect(&server.url(), Duration::from_secs(5))
        .await
        .expect("connect");
    for id in ROBOTS {
        c.register_robot(&RobotSpec {
            field_id: "default".into(),
            robot_id: id.into(),
            team: "blue".into(),
            localizer: proto::LocalizerKind::Mcl,
            initial_pose: None,
            ignore_modeled_ball: false,
        })
        .await
        .expect("register");
    }
    for k in 1..=FRAMES {
        for i in 0..ROBOTS.len() {
            c.push_frame(frame(i, k)).await.expect("frame applied");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.stop().await;
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files
}

/// Runs `locus ARGS` off the async workers (the server runs on them meanwhile);
/// returns its output and wall time.
async fn locus(args: Vec<String>) -> (Output, Duration) {
    tokio::task::spawn_blocking(move || {
        let start = Instant::now();
        let out = Command::new(env!("CARGO_BIN_EXE_locus"))
            .args(&args)
            .env_remove("RUST_LOG")
            .output()
            .expect("run locus");
        (out, start.elapsed())
    })
    .await
    .unwrap()
}

fn args(file: &Path, server: &Server, more: &[&str]) -> Vec<String> {
    let mut a = vec![
        "replay".to_string(),
        file.display().to_string(),
        "--server".into(),
        server.url(),
    ];
    a.extend(more.iter().map(|s| s.to_string()));
    a
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn locus_replay_reproduces_a_recording_exactly_as_fast_as_possible_and_at_speed_4() {
    let dir = temp_dir("replay-cli");
    let files = record(&dir).await;
    assert_eq!(files.len(), 1, "{files:?}");
    let file = &files[0];
    let sent = FRAMES as usize * ROBOTS.len();
    // The span the paced replay stretches: from the first recorded event to the last.
    let rec = Recording::read(&files).expect("read the recording");
    assert_eq!(rec.frames(), sent);
    let span_s = match (rec.items.first(), rec.items.last()) {
        (Some(a), Some(b)) => (b.time_us - a.time_us) as f64 / 1e6,
        _ => panic!("an empty recording"),
    };

    let fresh = Server::start(ServerConfig {
        seed: SEED,
        ..ServerConfig::default()
    })
    .await;

    // As fast as possible, the printed report: the field id `default` is taken on the
    // fresh server, so it is replayed under a new id seeded as the recorded one.
    let (o, _) = locus(args(file, &fresh, &["--as-fast-as-possible", "--compare"])).await;
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    println!("{out}");
    assert!(
        out.contains("field default replayed as default-replay-1\n"),
        "{out}"
    );
    assert!(
        out.contains(&format!("2 robots, {sent} frames in ")),
        "{out}"
    );
    assert!(out.contains(" (0 refused)\n"), "{out}");
    assert!(
        out.contains(&format!("recorded with server seed {SEED}\n")),
        "{out}"
    );
    assert!(
        out.contains(&format!(
            "{sent} of {sent} estimates identical to the recorded ones\n"
        )),
        "{out}"
    );

    // At 4× the recorded speed, as JSON.
    let (o, wall) = locus(args(file, &fresh, &["--speed", "4", "--compare", "--json"])).await;
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    assert_eq!(r["fields"]["default"], "default-replay-2", "{r}");
    assert_eq!(r["frames"], sent, "{r}");
    assert_eq!(r["refused"], 0, "{r}");
    assert_eq!(r["robots"], ROBOTS.len(), "{r}");
    assert_eq!(r["compared"], sent, "{r}");
    assert_eq!(r["identical"], sent, "{r}");
    for d in r["per_robot"].as_array().expect("per robot") {
        assert_eq!(d["identical"], FRAMES, "{d}");
        assert_eq!(d["position_m"]["max"], 0.0, "{d}");
    }
    // A measurement, not an assertion: the replay's own clock and the process's.
    println!(
        "replay --speed 4: frames pushed over {:.3} s, process wall time {:.3} s; \
         recording span {span_s:.3} s / 4 = {:.3} s",
        r["elapsed_s"].as_f64().unwrap_or(f64::NAN),
        wall.as_secs_f64(),
        span_s / 4.0
    );
    fresh.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}
