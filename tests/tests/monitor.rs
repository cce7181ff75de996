//! The live monitor in a real browser: a server with its HTTP side on an ephemeral
//! port, a simulated match of 10 robots (`locus sim` free scenario, real time) on the
//! `default` field, headless Chromium driven over WebDriver (chromedriver). The test
//! reads back what the page drew — each robot's marker and the ball's dominant mode
//! where the browser laid them out — and checks it against GetWorld, projecting the
//! poses onto the page itself from the field's carpet and the SVG's on-screen box.
//! Saves a screenshot; `scripts/figures.sh` makes the README's `docs/monitor.png` with it.
//!
//! Needs `chromium` and `chromedriver` on PATH (scripts/test.sh installs Debian's
//! chromium and chromium-driver).

use fantoccini::{Client, ClientBuilder};
use locus_client::proto;
use locus_client::sim::scenarios::Scenario;
use locus_client::sim::{SimOptions, run};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ROBOTS: usize = 10;

/// A program on PATH, or a panic that says what to install.
fn program(names: &[&str], package: &str) -> PathBuf {
    let path = std::env::var_os("PATH").unwrap_or_default();
    for dir in std::env::split_paths(&path) {
        for name in names {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    panic!("{names:?} not on PATH: install Debian's {package} (bash scripts/test.sh does)");
}

/// chromedriver on a free loopback port, killed when dropped.
struct Driver {
    child: Child,
    port: u16,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn start_driver() -> Driver {
    let exe = program(&["chromedriver"], "chromium-driver");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    let child = Command::new(exe)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chromedriver");
    let driver = Driver { child, port };
    let addr: SocketAddr = ([127, 0, 0, 1], port).into();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Ok((200, _)) = locus_tests::http::get(addr, "/status").await {
            return driver;
        }
        assert!(Instant::now() < deadline, "chromedriver did not start");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn open_browser(driver: &Driver) -> Client {
    let chromium = program(&["chromium", "chromium-browser"], "chromium");
    let caps = json!({
        "browserName": "chrome",
        "goog:chromeOptions": {
            "binary": chromium,
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                     "--disable-dev-shm-usage", "--window-size=1400,900",
                     "--hide-scrollbars"],
        },
    });
    let Value::Object(caps) = caps else {
        unreachable!("an object literal")
    };
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", driver.port))
        .await
        .expect("a WebDriver session with headless Chromium")
}

/// What the page drew, read back from the browser's layout (page pixels).
#[derive(Debug)]
struct Drawn {
    frames: u64,
    server_time_us: u64,
    robot_count: usize,
    /// The SVG's on-screen box: left, top, width, height.
    svg: [f64; 4],
    /// Each robot marker: id, centre of its body circle, quality it shows.
    robots: Vec<(String, [f64; 2], String)>,
    /// Centre of the ball's dominant (rank-0) mode ellipse.
    ball_mode: Option<[f64; 2]>,
}

const READ_BACK: &str = r#"
const svg = document.getElementById("field");
const r = svg.getBoundingClientRect();
const centre = (el) => { const b = el.getBoundingClientRect(); return [b.left + b.width / 2, b.top + b.height / 2]; };
const robots = [...document.querySelectorAll("g.robot")].map((g) =>
  [g.dataset.robotId, centre(g.querySelector("circle.body")), g.dataset.quality]);
const mode = document.querySelector('g.ball-mode[data-rank="0"] ellipse');
return {
  frames: svg.dataset.frames || "0",
  serverTimeUs: svg.dataset.serverTimeUs || "0",
  robotCount: svg.dataset.robotCount || "0",
  svg: [r.left, r.top, r.width, r.height],
  robots,
  ballMode: mode ? centre(mode) : null,
};
"#;

fn point(v: &Value) -> [f64; 2] {
    [v[0].as_f64().expect("x"), v[1].as_f64().expect("y")]
}

fn number(v: &Value) -> u64 {
    v.as_str()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("a number: {v}"))
}

async fn read_back(browser: &Client) -> Drawn {
    let v = browser.execute(READ_BACK, vec![]).await.expect("read back");
    Drawn {
        frames: number(&v["frames"]),
        server_time_us: number(&v["serverTimeUs"]),
        robot_count: number(&v["robotCount"]) as usize,
        svg: [0, 1, 2, 3].map(|i| v["svg"][i].as_f64().expect("svg box")),
        robots: v["robots"]
            .as_array()
            .expect("robots")
            .iter()
            .map(|r| {
                (
                    r[0].as_str().expect("id").to_string(),
                    point(&r[1]),
                    r[2].as_str().expect("quality").to_string(),
                )
            })
            .collect(),
        ball_mode: (!v["ballMode"].is_null()).then(|| point(&v["ballMode"])),
    }
}

/// Reads back until `ok` holds; at most `secs`.
async fn wait_for(browser: &Client, what: &str, secs: u64, ok: impl Fn(&Drawn) -> bool) -> Drawn {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let d = read_back(browser).await;
        if ok(&d) {
            return d;
        }
        assert!(
            Instant::now() < deadline,
            "{what}: not drawn within {secs} s: {d:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The page pixel of field point (x, y): the carpet stretched over the SVG's box,
/// y up on the field and down on screen.
fn project(carpet: &proto::Rect, svg: [f64; 4], x: f64, y: f64) -> [f64; 2] {
    [
        svg[0] + (x - carpet.x_min) / (carpet.x_max - carpet.x_min) * svg[2],
        svg[1] + (carpet.y_max - y) / (carpet.y_max - carpet.y_min) * svg[3],
    ]
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Distance from `p` to the segment a–b.
fn to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    distance(p, [a[0] + t * dx, a[1] + t * dy])
}

fn robot_xy(w: &proto::World, id: &str) -> Option<[f64; 2]> {
    let r = w.robots.iter().find(|r| r.robot_id == id)?;
    let p = r.pose.as_ref()?.pose.as_ref()?;
    Some([p.x, p.y])
}

fn mode_xy(w: &proto::World) -> Option<[f64; 2]> {
    let b = w.ball.as_ref().filter(|b| b.available)?;
    let p = b.modes.first()?.position.as_ref()?;
    Some([p.x, p.y])
}

fn quality_name(w: &proto::World, id: &str) -> &'static str {
    let q = w
        .robots
        .iter()
        .find(|r| r.robot_id == id)
        .and_then(|r| r.pose.as_ref())
        .map_or(0, |p| p.quality);
    match proto::Quality::try_from(q) {
        Ok(proto::Quality::Good) => "good",
        Ok(proto::Quality::Ok) => "ok",
        Ok(proto::Quality::Poor) => "poor",
        _ => "unknown",
    }
}

/// Page pixels of what GetWorld says, for every robot and the ball's dominant mode.
struct Expected {
    robots: Vec<(String, [f64; 2])>,
    ball_mode: Option<[f64; 2]>,
}

fn expected(w: &proto::World, carpet: &proto::Rect, svg: [f64; 4]) -> Expected {
    Expected {
        robots: w
            .robots
            .iter()
            .filter_map(|r| {
                let [x, y] = robot_xy(w, &r.robot_id)?;
                Some((r.robot_id.clone(), project(carpet, svg, x, y)))
            })
            .collect(),
        ball_mode: mode_xy(w).map(|[x, y]| project(carpet, svg, x, y)),
    }
}

fn expected_robot(e: &Expected, id: &str) -> [f64; 2] {
    e.robots
        .iter()
        .find(|(r, _)| r == id)
        .map(|(_, p)| *p)
        .unwrap_or_else(|| panic!("GetWorld has no robot {id}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_monitor_draws_the_live_match_as_get_world_reports_it() {
    let server = TestServer::start_with_http(ServerConfig::default()).await;
    let mut c = server.client().await;
    let carpet = c
        .get_field("default")
        .await
        .unwrap()
        .map
        .and_then(|m| m.carpet)
        .expect("the default field's carpet");
    let options = SimOptions {
        robots: Some(ROBOTS),
        duration_s: Some(60.0),
        realtime: true,
        ..SimOptions::new(server.url(), Scenario::Free)
    };
    let sim = tokio::spawn(async move { run(&options).await });

    let driver = start_driver().await;
    let browser = open_browser(&driver).await;
    browser
        .goto(&format!("{}/?field=default", server.http_url()))
        .await
        .expect("open the monitor");
    wait_for(&browser, "10 robots", 30, |d| {
        d.robot_count == ROBOTS && d.robots.len() == ROBOTS
    })
    .await;

    // Live updates: the drawn-world counter advances; the rate is measured, printed.
    let d0 = read_back(&browser).await;
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs(4)).await;
    let d1 = read_back(&browser).await;
    let hz = (d1.frames - d0.frames) as f64 / t0.elapsed().as_secs_f64();
    println!(
        "monitor: {} worlds drawn in {:.1} s = {hz:.1} Hz with {} robots (feed at {} Hz)",
        d1.frames - d0.frames,
        t0.elapsed().as_secs_f64(),
        d1.robot_count,
        ServerConfig::default().http.feed_rate_hz
    );
    assert!(
        d1.frames >= d0.frames + 4,
        "no live updates: {d0:?} then {d1:?}"
    );
    assert!(d1.server_time_us > d0.server_time_us);

    // While the match runs: the drawn world is newer than one GetWorld and older than
    // the next, so each marker lies on the way between their projections, within 3 px
    // plus what the robot moved between the two (about one feed period). An estimate
    // can jump off that chord between two samples (an MCL resampling, frames bunched by
    // a loaded machine), so most markers, not all, must lie on it; the still world
    // below is checked to the pixel.
    let (mut on_chord, mut markers) = (0usize, 0usize);
    for round in 0..3 {
        let w1 = c.get_world("default", 0).await.unwrap();
        let d = wait_for(&browser, "a world newer than GetWorld", 5, |d| {
            d.server_time_us > w1.server_time_us
        })
        .await;
        let w2 = c.get_world("default", 0).await.unwrap();
        assert!(d.server_time_us <= w2.server_time_us);
        assert_eq!(d.robots.len(), w2.robots.len());
        let (e1, e2) = (expected(&w1, &carpet, d.svg), expected(&w2, &carpet, d.svg));
        for (id, at, _) in &d.robots {
            let (a, b) = (expected_robot(&e1, id), expected_robot(&e2, id));
            let off = to_segment(*at, a, b);
            markers += 1;
            if off <= 3.0 + distance(a, b) {
                on_chord += 1;
            } else {
                println!(
                    "live round {round}: robot {id} drawn at {at:?}, GetWorld between {a:?} and {b:?} (off {off:.1} px)"
                );
            }
        }
        println!(
            "live round {round}: {} robots drawn ({:.0} ms between the two GetWorlds)",
            d.robots.len(),
            (w2.server_time_us - w1.server_time_us) as f64 / 1e3
        );
    }
    println!("live: {on_chord} of {markers} markers between their two GetWorld projections");
    assert!(
        on_chord * 10 >= markers * 8,
        "only {on_chord} of {markers} live markers lie between their GetWorld projections"
    );

    let shot = screenshot(&browser).await;
    println!("screenshot: {}", shot.display());

    // Stopped: nothing changes any more, so the drawn world is GetWorld's, to the pixel.
    sim.abort();
    let _ = sim.await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let w = c.get_world("default", 0).await.unwrap();
    assert_eq!(w.robots.len(), ROBOTS, "the aborted match left its robots");
    let d = wait_for(&browser, "the still world", 5, |d| {
        d.server_time_us > w.server_time_us
    })
    .await;
    let e = expected(&w, &carpet, d.svg);
    assert_eq!(d.robot_count, w.robots.len());
    let mut drawn_ids: Vec<&str> = d.robots.iter().map(|(id, _, _)| id.as_str()).collect();
    drawn_ids.sort_unstable();
    let world_ids: Vec<&str> = w.robots.iter().map(|r| r.robot_id.as_str()).collect();
    assert_eq!(drawn_ids, world_ids);
    for (id, at, quality) in &d.robots {
        let want = expected_robot(&e, id);
        assert!(
            distance(*at, want) <= 1.0,
            "robot {id} drawn at {at:?}, GetWorld at {want:?}"
        );
        assert_eq!(quality, quality_name(&w, id), "robot {id}'s quality colour");
    }
    match (d.ball_mode, e.ball_mode) {
        (Some(at), Some(want)) => assert!(
            distance(at, want) <= 1.0,
            "ball mode drawn at {at:?}, GetWorld's at {want:?}"
        ),
        other => panic!("ball mode drawn / in GetWorld: {other:?}"),
    }
    println!(
        "still world: {} robots and the ball's dominant mode within 1 px",
        d.robots.len()
    );

    // The map: one marker per beacon and goal of GetField's map.
    let map = c.get_field("default").await.unwrap().map.expect("map");
    let counts = browser
        .execute(
            "return [document.querySelectorAll('g.beacon').length, \
                     document.querySelectorAll('polygon.goal').length];",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(counts, json!([map.landmarks.len(), map.goals.len()]));

    // Border lines of a robot's last frame, drawn in its pose.
    border_lines_in_the_robots_pose(&browser, &mut c, &carpet).await;
    browser.close().await.expect("close the browser");
}

/// A robot whose last frame saw two border lines: the page draws both, their ends
/// turned by the robot's estimated pose from GetWorld.
async fn border_lines_in_the_robots_pose(
    browser: &Client,
    c: &mut locus_client::LocusClient,
    carpet: &proto::Rect,
) {
    let spec = locus_client::RobotSpec {
        field_id: "default".into(),
        robot_id: "liner".into(),
        team: "red".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: Some(proto::PoseWithSigma {
            pose: Some(proto::Pose2 {
                x: -1.0,
                y: 0.5,
                theta: 0.6,
            }),
            sigma_xy: 0.05,
            sigma_theta: 0.05,
        }),
        ignore_modeled_ball: false,
    };
    c.register_robot(&spec).await.unwrap();
    let seen = [([0.5, -0.4], [0.9, 0.3]), ([0.3, 0.2], [1.2, 0.6])];
    let v2 = |p: [f64; 2]| Some(proto::Vec2 { x: p[0], y: p[1] });
    c.push_frame(proto::Frame {
        field_id: "default".into(),
        robot_id: "liner".into(),
        sequence: 1,
        capture_time_us: 1,
        odometry: Some(proto::Odometry::default()),
        border_lines: seen
            .iter()
            .map(|(a, b)| proto::LineSegment {
                start: v2(*a),
                end: v2(*b),
            })
            .collect(),
        ..Default::default()
    })
    .await
    .unwrap();
    let w = c.get_world("default", 0).await.unwrap();
    let pose = w
        .robots
        .iter()
        .find(|r| r.robot_id == "liner")
        .and_then(|r| r.pose.as_ref()?.pose)
        .expect("liner's pose");
    let d = wait_for(browser, "the robot with border lines", 5, |d| {
        d.server_time_us > w.server_time_us
    })
    .await;
    let lines = browser
        .execute(
            r#"const svg = document.getElementById("field");
               const r = svg.getBoundingClientRect(), k = r.width / svg.viewBox.baseVal.width;
               return [...document.querySelectorAll('line.border-line[data-robot-id="liner"]')]
                 .map((l) => [r.left + k * l.x1.baseVal.value, r.top + k * l.y1.baseVal.value,
                              r.left + k * l.x2.baseVal.value, r.top + k * l.y2.baseVal.value]);"#,
            vec![],
        )
        .await
        .unwrap();
    let lines = lines.as_array().expect("lines");
    assert_eq!(lines.len(), seen.len(), "{lines:?}");
    let (cos, sin) = (pose.theta.cos(), pose.theta.sin());
    let field = |p: [f64; 2]| {
        let x = pose.x + cos * p[0] - sin * p[1];
        let y = pose.y + sin * p[0] + cos * p[1];
        project(carpet, d.svg, x, y)
    };
    for (drawn, (a, b)) in lines.iter().zip(seen) {
        let got = [0, 1, 2, 3].map(|i| drawn[i].as_f64().expect("coordinate"));
        let (wa, wb) = (field(a), field(b));
        assert!(
            distance([got[0], got[1]], wa) <= 1.0 && distance([got[2], got[3]], wb) <= 1.0,
            "border line drawn {got:?}, expected {wa:?} – {wb:?}"
        );
    }
    println!(
        "border lines: {} drawn in the robot's pose within 1 px",
        lines.len()
    );
}

/// Saves a screenshot of the running match and checks it is a PNG with the field in
/// it: into `LOCUS_SCREENSHOT` when set (`scripts/figures.sh` writes the README's
/// `docs/monitor.png` so), else into the test's scratch directory, so a test run never
/// changes the checkout.
async fn screenshot(browser: &Client) -> PathBuf {
    let png = browser.screenshot().await.expect("screenshot");
    let img = image::load_from_memory(&png).expect("a PNG").to_rgb8();
    assert!(
        img.width() >= 900 && img.height() >= 500,
        "{}x{}",
        img.width(),
        img.height()
    );
    // The carpet's green (#1f7a33) is on it.
    assert!(img.pixels().filter(|p| p.0 == [0x1f, 0x7a, 0x33]).count() > 10_000);
    let path = std::env::var_os("LOCUS_SCREENSHOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("monitor.png"));
    std::fs::write(&path, &png).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
    path
}
