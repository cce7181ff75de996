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
            shutdown: Some(tx),
            handle: Some(handle),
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
