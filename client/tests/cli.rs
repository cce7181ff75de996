//! The real `locus` binary against a real server on 127.0.0.1:0: error lines and
//! exit statuses for each mistake, flags that offline commands refuse, and `--json`
//! output that parses and carries the numbers of the text tables.

use locus_client::proto;
use locus_client::{LocusClient, RobotSpec};
use locus_server::config::ServerConfig;
use serde_json::Value;
use std::net::SocketAddr;
use std::process::{Command, Output};
use std::time::Duration;
use tokio::sync::oneshot;

struct Server {
    addr: SocketAddr,
    _stop: oneshot::Sender<()>,
}

async fn server() -> Server {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    tokio::spawn(locus_server::run(
        listener,
        ServerConfig::default(),
        async move {
            let _ = rx.await;
        },
    ));
    Server { addr, _stop: tx }
}

/// Runs `locus ARGS` off the async workers (the server runs on them meanwhile).
async fn locus(args: &[&str]) -> Output {
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_locus"))
            .args(&args)
            .env_remove("RUST_LOG")
            .output()
            .expect("run locus")
    })
    .await
    .unwrap()
}

/// Starts `locus ARGS` in the background (stderr captured, stdout as given), for the
/// tests that act on it while it runs.
fn spawn_locus(args: &[&str], stdout: std::process::Stdio) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_locus"))
        .args(args)
        .env_remove("RUST_LOG")
        .stdout(stdout)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start locus")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn url(s: &Server) -> String {
    format!("http://{}", s.addr)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unknown_field_is_one_not_found_line_and_exit_3() {
    let s = server().await;
    let o = locus(&["field", "nowhere", "--server", &url(&s)]).await;
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert_eq!(
        stderr(&o),
        "error: NOT_FOUND: field_id: no field 'nowhere'\n"
    );

    let o = locus(&["create-field", "default", "--server", &url(&s)]).await;
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.starts_with("error: ALREADY_EXISTS: "), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert_eq!(err.matches("already exists").count(), 1, "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nothing_listening_gives_a_hint_and_exit_4() {
    // A loopback port that was free a moment ago.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let server = format!("127.0.0.1:{port}");
    let o = locus(&["fields", "--server", &server, "--connect-timeout", "3"]).await;
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let err = stderr(&o);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 2, "{err}");
    assert!(
        lines[0].starts_with(&format!("error: cannot connect to http://{server}: ")),
        "{err}"
    );
    assert!(lines[0].to_lowercase().contains("refused"), "{err}");
    assert!(!lines[0].contains("transport error"), "{err}");
    assert!(lines[0].matches("tcp connect error").count() <= 1, "{err}");
    assert!(
        lines[1].starts_with(&format!("hint: is locus-server running on {server}?")),
        "{err}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_url_without_scheme_is_http_and_https_never_falls_back_to_plaintext() {
    let s = server().await;
    let bare = s.addr.to_string();
    let o = locus(&["fields", "--server", &bare]).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stdout(&o).contains("default"));

    // The server speaks plaintext: https:// is a failed connection, not plaintext.
    let o = locus(&["fields", "--server", &format!("https://{bare}")]).await;
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stdout(&o).is_empty());
    let err = stderr(&o);
    assert!(
        err.starts_with("error: cannot connect to https://"),
        "{err}"
    );

    // TLS flags with a plaintext URL are a usage error, not ignored.
    let o = locus(&["fields", "--server", &bare, "--ca", "/nonexistent.pem"]).await;
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("need an https:// server URL"),
        "{}",
        stderr(&o)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn offline_commands_do_not_take_server_flags() {
    for args in [
        &["lines", "view.png", "--server", "http://127.0.0.1:1"][..],
        &["lines", "view.png", "--connect-timeout", "1"],
        &["sim", "calibrate", "--server", "http://127.0.0.1:1"],
        &["completions", "bash", "--server", "http://127.0.0.1:1"],
        &["--server", "http://127.0.0.1:1", "fields"],
    ] {
        let o = locus(args).await;
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains("unexpected argument"), "{args:?}");
    }
    // A bad value is a usage error too.
    let o = locus(&["fields", "--connect-timeout", "-1"]).await;
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = locus(&["load", "--server", "http://192.0.2.1:50051"]).await;
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("only targets loopback"),
        "{}",
        stderr(&o)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ball_fusion_takes_the_proto_names_and_presets_are_listed() {
    let s = server().await;
    for (id, value) in [
        ("a", "belief-merge"),
        ("b", "BELIEF_MERGE"),
        ("c", "BALL_FUSION_MODE_BELIEF_MERGE"),
        ("d", "PERCEPT_RELATIONS"),
    ] {
        let o = locus(&[
            "create-field",
            id,
            "--preset",
            "middle-size-2001",
            "--ball-fusion",
            value,
            "--server",
            &url(&s),
        ])
        .await;
        assert_eq!(o.status.code(), Some(0), "{value}: {}", stderr(&o));
    }
    let o = locus(&["fields", "--json", "--server", &url(&s)]).await;
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let fusion = |id: &str| {
        v.as_array()
            .unwrap()
            .iter()
            .find(|f| f["field_id"] == id)
            .unwrap()["ball_fusion"]
            .clone()
    };
    assert_eq!(fusion("c"), "belief-merge");
    assert_eq!(fusion("d"), "percept-relations");

    let o = locus(&["create-field", "--help"]).await;
    assert!(
        stdout(&o).contains("[possible values: four-legged-2005, middle-size-2001]"),
        "{}",
        stdout(&o)
    );
    let o = locus(&["create-field", "x", "--preset", "nope"]).await;
    assert_eq!(o.status.code(), Some(2));
}

/// The numbers of a text table row: every cell that parses as f64.
fn numbers(line: &str) -> Vec<f64> {
    line.split_whitespace()
        .filter_map(|c| c.parse().ok())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_output_parses_and_matches_the_tables() {
    let s = server().await;
    let u = url(&s);

    // fields
    let text = stdout(&locus(&["fields", "--server", &u]).await);
    let v: Value =
        serde_json::from_str(&stdout(&locus(&["fields", "--json", "--server", &u]).await)).unwrap();
    let f = &v[0];
    assert_eq!(f["field_id"], "default");
    let row = text.lines().find(|l| l.starts_with("default ")).unwrap();
    let counts: Vec<f64> = ["robots", "landmarks", "goals", "walls"]
        .iter()
        .map(|k| f[*k].as_f64().unwrap())
        .collect();
    assert_eq!(numbers(row), counts);

    // field: every beacon's position
    let text = stdout(&locus(&["field", "default", "--server", &u]).await);
    let v: Value = serde_json::from_str(&stdout(
        &locus(&["field", "default", "--json", "--server", &u]).await,
    ))
    .unwrap();
    let landmarks = v["landmarks"].as_array().unwrap();
    assert!(!landmarks.is_empty());
    for l in landmarks {
        let id = l["id"].as_str().unwrap();
        let row = text
            .lines()
            .find(|r| r.split_whitespace().nth(1) == Some(id))
            .unwrap_or_else(|| panic!("no row for {id}:\n{text}"));
        let n = numbers(row);
        for (k, want) in [
            (0, l["position_m"][0].as_f64()),
            (1, l["position_m"][1].as_f64()),
        ] {
            assert!((n[k] - want.unwrap()).abs() < 1e-3, "{id}: {row}");
        }
        assert!(
            (n[2] - l["radius_m"].as_f64().unwrap()).abs() < 1e-3,
            "{id}"
        );
    }

    // world: a registered robot
    let mut c = LocusClient::connect(&u, Duration::from_secs(5))
        .await
        .unwrap();
    c.register_robot(&RobotSpec {
        field_id: "default".into(),
        robot_id: "r1".into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: Some(proto::PoseWithSigma {
            pose: Some(proto::Pose2 {
                x: -1.0,
                y: 0.5,
                theta: 0.25,
            }),
            sigma_xy: 0.1,
            sigma_theta: 0.1,
        }),
        ignore_modeled_ball: false,
    })
    .await
    .unwrap();
    let text = stdout(&locus(&["world", "--server", &u]).await);
    let v: Value = serde_json::from_str(&stdout(
        &locus(&["world", "default", "--json", "--server", &u]).await,
    ))
    .unwrap();
    let r = &v["robots"][0];
    assert_eq!(r["robot_id"], "r1");
    assert_eq!(r["localizer"], "mcl");
    let row = text.lines().find(|l| l.starts_with("robot r1")).unwrap();
    let n = numbers(row);
    // frames, x, y, θ, entropy
    assert_eq!(n[0], r["frames"].as_f64().unwrap());
    for (k, key) in [(1, "x_m"), (2, "y_m"), (3, "theta_rad")] {
        assert!(
            (n[k] - r[key].as_f64().unwrap()).abs() < 1e-3,
            "{key}: {row}"
        );
    }
    assert!(
        (n[4] - r["entropy_bits"].as_f64().unwrap()).abs() < 1e-2,
        "{row}"
    );

    // world --watch: bounded by --count
    let o = locus(&[
        "world", "--watch", "--rate", "20", "--count", "3", "--json", "--server", &u,
    ])
    .await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let snapshots: Vec<Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(snapshots.len(), 3);
    assert!(snapshots.iter().all(|w| w["robots"][0]["robot_id"] == "r1"));
    let o = locus(&[
        "world", "--watch", "--rate", "20", "--count", "2", "--server", &u,
    ])
    .await;
    assert_eq!(stdout(&o).matches("robot r1").count(), 2, "{}", stdout(&o));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_report_marks_robots_not_expected_to_localize() {
    let s = server().await;
    let u = url(&s);
    let args = [
        "sim",
        "experiment-a",
        "--duration",
        "0.5",
        "--server",
        &u,
        "--run-tag",
        "t1",
    ];
    let o = locus(&[&args[..], &["--json"]].concat()).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let v: Value = serde_json::from_str(&stdout(&o)).unwrap();
    for r in v["robots"].as_array().unwrap() {
        assert_eq!(r["expected_to_converge"], false, "{r}");
    }
    let o = locus(&args).await;
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let text = stdout(&o);
    let r1 = text
        .lines()
        .find(|l| l.starts_with("robot r1"))
        .unwrap_or_else(|| panic!("{text}"));
    assert!(
        r1.contains("not expected to localize") || r1.contains("localized (not expected)"),
        "{text}"
    );
    // The same seed gives the same run: the table shows the JSON's numbers.
    let json_r1 = &v["robots"][0];
    let n = numbers(&r1.replace(" m", "").replace('°', ""));
    assert!(
        (n[0] - json_r1["pose_rmse_m"].as_f64().unwrap()).abs() < 2e-3,
        "{r1}"
    );
    assert!(
        (n[2] - json_r1["final_error_m"].as_f64().unwrap()).abs() < 2e-3,
        "{r1}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn completions_are_printed_for_each_shell() {
    for shell in ["bash", "zsh", "fish"] {
        let o = locus(&["completions", shell]).await;
        assert_eq!(o.status.code(), Some(0), "{shell}");
        let script = stdout(&o);
        assert!(
            script.contains("locus") && script.contains("create-field"),
            "{shell}"
        );
    }
}

/// SIGTERM in the middle of `locus load`: the run deletes its fields and exits non-zero.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sigterm_load_leaves_no_fields_behind() {
    let s = server().await;
    let child = spawn_locus(
        &[
            "load",
            "--server",
            &url(&s),
            "--fields",
            "3",
            "--robots-per-field",
            "2",
            "--duration",
            "60",
        ],
        std::process::Stdio::null(),
    );
    let mut c = LocusClient::connect(&url(&s), Duration::from_secs(5))
        .await
        .unwrap();
    let load_fields = |fields: Vec<proto::Field>| {
        fields
            .into_iter()
            .filter(|f| f.field_id.starts_with("load-"))
            .count()
    };
    let mut seen = 0;
    for _ in 0..200 {
        seen = load_fields(c.list_fields().await.unwrap());
        if seen == 3 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    assert_eq!(seen, 3, "the load created its fields");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let pid = child.id().to_string();
    let term = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(term.success());
    let out = tokio::task::spawn_blocking(move || child.wait_with_output().unwrap())
        .await
        .unwrap();
    assert!(!out.status.success(), "an interrupted load exits non-zero");
    assert!(stderr(&out).contains("interrupted"), "{}", stderr(&out));
    assert_eq!(
        load_fields(c.list_fields().await.unwrap()),
        0,
        "fields left behind"
    );
}

/// `locus load --max` whose run loses its server for good: the search stops there
/// with an error naming the run and the failed robots, not "not even --rate held"
/// as if the rate had only been too high (nor, for a later run, a best rate).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_max_fails_on_a_run_whose_robots_failed_for_good() {
    let first = server().await;
    let child = spawn_locus(
        &[
            "load",
            "--max",
            "--server",
            &url(&first),
            "--fields",
            "1",
            "--robots-per-field",
            "2",
            "--rate",
            "5",
            "--duration",
            "3",
            "--give-up-after",
            "0.3",
            "--ceiling-seconds",
            "0",
        ],
        std::process::Stdio::piped(),
    );
    let mut c = LocusClient::connect(&url(&first), Duration::from_secs(5))
        .await
        .unwrap();
    // The first run's field with both its robots registered: the run is streaming.
    let mut started = false;
    for _ in 0..1000 {
        let fields = c.list_fields().await.unwrap();
        if let Some(f) = fields.iter().find(|f| f.field_id.starts_with("load-")) {
            let world = c.get_world(&f.field_id, 0).await.unwrap();
            if world.robots.len() == 2 {
                started = true;
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(started, "the first run registered its robots");
    tokio::time::sleep(Duration::from_millis(300)).await;
    drop(first);
    let out = tokio::time::timeout(
        Duration::from_secs(60),
        tokio::task::spawn_blocking(move || child.wait_with_output().unwrap()),
    )
    .await
    .expect("locus load --max ends by itself")
    .unwrap();
    assert!(!out.status.success(), "{}", stdout(&out));
    let err = stderr(&out);
    assert!(
        err.contains("2 of 2 robots failed for good in the run at 5.0 Hz"),
        "{err}"
    );
    // The run is still reported.
    assert!(
        stdout(&out).contains("rate 5.0 Hz × 2 robots"),
        "{}",
        stdout(&out)
    );
}

/// SIGTERM in the middle of `locus sim free`, which joins the existing `default` field:
/// the run unregisters its robots there (and only its own) and exits non-zero.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sigterm_free_sim_leaves_no_robots_behind() {
    let s = server().await;
    let mut c = LocusClient::connect(&url(&s), Duration::from_secs(5))
        .await
        .unwrap();
    // Somebody else's robot on the same field stays.
    c.register_robot(&RobotSpec {
        field_id: "default".into(),
        robot_id: "sim-1".into(),
        team: String::new(),
        localizer: proto::LocalizerKind::Mcl,
        initial_pose: None,
        ignore_modeled_ball: false,
    })
    .await
    .unwrap();
    let child = spawn_locus(
        &[
            "sim",
            "free",
            "--server",
            &url(&s),
            "--robots",
            "3",
            "--duration",
            "600",
            "--realtime",
        ],
        std::process::Stdio::null(),
    );
    let robots =
        |w: proto::World| -> Vec<String> { w.robots.into_iter().map(|r| r.robot_id).collect() };
    let mut seen = Vec::new();
    for _ in 0..400 {
        seen = robots(c.get_world("default", 0).await.unwrap());
        if seen.len() == 4 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    assert_eq!(seen.len(), 4, "the run registered its robots: {seen:?}");
    assert!(
        seen.iter()
            .filter(|id| *id != "sim-1")
            .all(|id| id.starts_with("sim-") && id.len() > 6),
        "the run's robots carry its tag: {seen:?}"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    let pid = child.id().to_string();
    let term = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(term.success());
    let out = tokio::task::spawn_blocking(move || child.wait_with_output().unwrap())
        .await
        .unwrap();
    assert!(!out.status.success(), "an interrupted sim exits non-zero");
    assert!(stderr(&out).contains("interrupted"), "{}", stderr(&out));
    assert_eq!(
        robots(c.get_world("default", 0).await.unwrap()),
        ["sim-1"],
        "the run's robots were unregistered, the other one kept"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fields_cluster_lists_every_server_and_flags_a_field_on_two() {
    let (a, b) = (server().await, server().await);
    for (s, id) in [(&a, "north"), (&b, "south")] {
        let mut c = LocusClient::connect(&url(s), Duration::from_secs(5))
            .await
            .unwrap();
        c.create_field(
            id,
            "four-legged-2005",
            proto::BallFusionMode::PerceptRelations,
        )
        .await
        .unwrap();
    }
    let cluster = format!("{},{}", url(&a), url(&b));
    // Both servers have the built-in `default`: listed on both, and the listing fails.
    let o = locus(&["fields", "--cluster", &cluster, "--json"]).await;
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let rows: Value = serde_json::from_str(&stdout(&o)).unwrap();
    let on = |field: &str| -> Vec<String> {
        rows.as_array()
            .unwrap()
            .iter()
            .filter(|r| r["field_id"] == field)
            .map(|r| r["server"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(on("north"), vec![url(&a)]);
    assert_eq!(on("south"), vec![url(&b)]);
    assert_eq!(on("default").len(), 2);
    let table = locus(&["fields", "--cluster", &cluster]).await;
    assert!(!table.status.success());
    assert!(
        stderr(&table).contains("'default' is on 2 servers"),
        "{}",
        stderr(&table)
    );
    assert!(stdout(&table).starts_with("SERVER"), "{}", stdout(&table));
    // A server that does not answer is an error (exit 4) after the others are listed.
    let dead = format!("{},http://127.0.0.1:1", url(&a));
    let o = locus(&["fields", "--cluster", &dead, "--connect-timeout", "1"]).await;
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stdout(&o).contains("north"), "{}", stdout(&o));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_prints_serving_or_exits_4_without_a_server() {
    let s = server().await;
    let o = locus(&["health", "--server", &url(&s)]).await;
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o).trim(), "SERVING");
    let o = locus(&[
        "health",
        "--server",
        "http://127.0.0.1:1",
        "--connect-timeout",
        "1",
    ])
    .await;
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
}
