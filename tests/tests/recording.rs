//! MCAP recording and replay through real servers: a session of known frames from
//! three walking robots (concurrent streams, a ResetRobot in the middle) recorded with
//! `[record]`, the file read by the Python `mcap` package (tests/read_recording.py,
//! decoding with the embedded schemas) and checked against what was sent and
//! answered, and its Foxglove channels (a `foxglove.SceneUpdate` per World snapshot,
//! a `foxglove.PoseInFrame` per estimate) against the locus messages beside them;
//! then replayed into fresh servers, where the same seed reproduces every
//! estimate exactly — under the recorded field id and under a new one — and another
//! seed does not.

use locus_client::frames::Pose;
use locus_client::noise::NoiseModel;
use locus_client::replay::recording::Recording;
use locus_client::replay::{Pace, replay};
use locus_client::{LocusClient, RobotSpec, proto};
use locus_field::geometry::normalize_angle;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use locus_tests::walker::frame;
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const FIELD: &str = "match";
const ROBOTS: [&str; 3] = ["r1", "r2", "r3"];
const FRAMES: u64 = 120;
const FRAME_US: u64 = 33_333;
/// r3 is reset to a pose after this many frames.
const RESET_AFTER: u64 = 60;
const BALL: (f64, f64) = (0.6, -0.4);

/// What one robot sent and got back.
struct RobotRun {
    robot_id: String,
    sequences: Vec<u64>,
    estimates: Vec<proto::Estimate>,
}

/// A fresh directory under the system temp dir.
fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("locus-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

fn recording_config(dir: &Path, seed: u64) -> ServerConfig {
    let mut config = ServerConfig {
        seed,
        ..ServerConfig::default()
    };
    config.record.dir = dir.display().to_string();
    config.record.world_rate_hz = 10.0;
    config
}

/// Robot `i` walks a 0.8 m circle from its own phase, head panning.
fn walk(i: usize, t: f64) -> (Pose, f64) {
    let a = 0.25 / 0.8 * t + i as f64 * 2.1;
    let pose = Pose {
        x: 0.8 * a.cos(),
        y: 0.8 * a.sin(),
        theta: normalize_angle(a + std::f64::consts::FRAC_PI_2),
    };
    (
        pose,
        50f64.to_radians() * (std::f64::consts::PI * t + i as f64).sin(),
    )
}

async fn robot(mut c: LocusClient, map: proto::FieldMap, i: usize) -> RobotRun {
    let robot_id = ROBOTS[i];
    let mut s = c.open_frame_stream().await.expect("open stream");
    let mut rng = StdRng::seed_from_u64(100 + i as u64);
    let mut run = RobotRun {
        robot_id: robot_id.into(),
        sequences: Vec::new(),
        estimates: Vec::new(),
    };
    let mut prev = walk(i, 0.0).0;
    for k in 1..=FRAMES {
        let (pose, pan) = walk(i, k as f64 * FRAME_US as f64 / 1e6);
        if robot_id == "r3" && k == RESET_AFTER + 1 {
            c.reset_robot(
                FIELD,
                robot_id,
                Some(proto::PoseWithSigma {
                    pose: Some(proto::Pose2 {
                        x: pose.x,
                        y: pose.y,
                        theta: pose.theta,
                    }),
                    sigma_xy: 0.1,
                    sigma_theta: 0.1,
                }),
            )
            .await
            .expect("reset r3");
        }
        let f = frame(
            &map,
            FIELD,
            robot_id,
            k,
            k * FRAME_US,
            &prev,
            &pose,
            pan,
            Some(BALL),
            NoiseModel::default(),
            true,
            &mut rng,
        );
        prev = pose;
        run.sequences.push(k);
        run.estimates.push(s.exchange(f).await.expect("estimate"));
    }
    run
}

/// Creates the field, registers the robots and runs them concurrently, each on its
/// own stream, so their frames interleave as the scheduler has it.
async fn session(server: &TestServer) -> Vec<RobotRun> {
    let mut c = server.client().await;
    let field = c
        .create_field(
            FIELD,
            "four-legged-2005",
            proto::BallFusionMode::PerceptRelations,
        )
        .await
        .expect("create field");
    for id in ROBOTS {
        c.register_robot(&RobotSpec {
            field_id: FIELD.into(),
            robot_id: id.into(),
            team: "blue".into(),
            localizer: proto::LocalizerKind::Mcl,
            initial_pose: None,
            ignore_modeled_ball: false,
        })
        .await
        .expect("register");
    }
    let map = field.map.expect("map");
    let tasks: Vec<_> = (0..ROBOTS.len())
        .map(|i| tokio::spawn(robot(c.clone(), map.clone(), i)))
        .collect();
    let mut runs = Vec::new();
    for t in tasks {
        runs.push(t.await.expect("robot task"));
    }
    // Time for World snapshots of the finished field.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    runs
}

/// The recording files of `dir`, in name order.
fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("read recording dir")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    v.sort();
    v
}

/// tests/read_recording.py's summary of one file.
fn python_summary(file: &Path) -> Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/read_recording.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(file)
        .output()
        .expect("run python3 (bash scripts/test.sh installs mcap and mcap-protobuf-support)");
    assert!(
        out.status.success(),
        "read_recording.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from read_recording.py")
}

/// An f64 from the bits read_recording.py sends.
fn from_bits(v: &Value) -> f64 {
    f64::from_bits(v.as_u64().expect("bits"))
}

/// The Foxglove channels draw what the locus messages beside them hold: each scene
/// (one per World snapshot, at its time) replaces everything with the snapshot's
/// posed robots (an arrow at each pose, heading included) and its ball; each robot's
/// poses are its estimates, one for one, in the field's frame.
fn check_foxglove(s: &Value, runs: &[RobotRun]) {
    const ALL: u64 = 1;
    for f in ["default", FIELD] {
        let worlds = s["world_states"][format!("/locus/{f}/world")]
            .as_array()
            .expect("world snapshots");
        let scenes = s["scenes"][format!("/locus/{f}/scene")]
            .as_array()
            .expect("scenes");
        assert_eq!(scenes.len(), worlds.len(), "one scene per World of {f}");
        let mut drawn_balls = 0;
        for (scene, world) in scenes.iter().zip(worlds) {
            assert_eq!(scene[0], world[0], "{f}: the scene has its World's time");
            assert_eq!(scene[1], serde_json::json!([ALL]), "{f}: replaces all");
            let mut want: Vec<(String, f64, f64, f64)> = world[1]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| {
                    (
                        format!("robot/{}", r[0].as_str().unwrap()),
                        from_bits(&r[1]),
                        from_bits(&r[2]),
                        r[3].as_f64().unwrap(),
                    )
                })
                .collect();
            if let Some(b) = world[2].as_array() {
                want.push(("ball".into(), from_bits(&b[0]), from_bits(&b[1]), 0.0));
                drawn_balls += 1;
            }
            let got = scene[2].as_array().unwrap();
            assert_eq!(got.len(), want.len(), "{f}: {got:?} vs {want:?}");
            for (g, (id, x, y, theta)) in got.iter().zip(&want) {
                assert_eq!(g[0].as_str(), Some(id.as_str()), "{f}");
                assert_eq!(g[1].as_str(), Some(f), "{f}: in the field's frame");
                assert_eq!((from_bits(&g[2]), from_bits(&g[3])), (*x, *y), "{f} {id}");
                let dtheta = normalize_angle(g[4].as_f64().unwrap() - theta);
                assert!(dtheta.abs() < 1e-9, "{f} {id}: heading off by {dtheta}");
            }
        }
        if f == FIELD {
            assert!(drawn_balls > 0, "the ball of {f} was drawn");
        }
    }
    for run in runs {
        let topic = format!("/locus/{FIELD}/{}/pose", run.robot_id);
        let poses = s["poses"][&topic].as_array().expect("poses of the robot");
        assert_eq!(poses.len(), run.estimates.len(), "{topic}");
        for (got, sent) in poses.iter().zip(&run.estimates) {
            let p = sent.pose.unwrap().pose.unwrap();
            assert_eq!(got[0].as_str(), Some(FIELD), "{topic}");
            assert_eq!(
                (from_bits(&got[1]), from_bits(&got[2])),
                (p.x, p.y),
                "{topic}"
            );
            let dtheta = normalize_angle(got[3].as_f64().unwrap() - p.theta);
            assert!(dtheta.abs() < 1e-9, "{topic}: heading off by {dtheta}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recording_holds_every_frame_and_estimate_with_schemas_python_mcap_reads() {
    let dir = temp_dir("record");
    let config = recording_config(&dir, 7);
    let server = TestServer::start(config).await;
    let runs = session(&server).await;
    server.stop().await.expect("server stops");

    let files = files(&dir);
    assert_eq!(files.len(), 1, "one file below the size limit: {files:?}");
    let s = python_summary(&files[0]);

    let server_meta = &s["metadata"]["locus.server"];
    assert_eq!(server_meta["seed"], "7");
    assert!(
        server_meta["config_toml"]
            .as_str()
            .is_some_and(|t| t.contains("[mcl]")),
        "{server_meta}"
    );

    // Every channel, with the schema of its message type, encoded as protobuf.
    let mut expected: BTreeMap<String, &str> = BTreeMap::new();
    for f in ["default", FIELD] {
        expected.insert(format!("/locus/{f}/field"), "locus.v1.CreateFieldRequest");
        expected.insert(format!("/locus/{f}/world"), "locus.v1.World");
        expected.insert(format!("/locus/{f}/scene"), "foxglove.SceneUpdate");
    }
    for r in ROBOTS {
        let at = format!("/locus/{FIELD}/{r}");
        expected.insert(format!("{at}/register"), "locus.v1.RegisterRobotRequest");
        expected.insert(format!("{at}/frame"), "locus.v1.Frame");
        expected.insert(format!("{at}/estimate"), "locus.v1.Estimate");
        expected.insert(format!("{at}/pose"), "foxglove.PoseInFrame");
    }
    expected.insert(
        format!("/locus/{FIELD}/r3/reset"),
        "locus.v1.ResetRobotRequest",
    );
    let channels = s["channels"].as_object().expect("channels");
    let topics: BTreeSet<&String> = channels.keys().collect();
    assert_eq!(topics, expected.keys().collect(), "channel names");
    for (topic, schema) in &expected {
        let ch = &channels[topic];
        assert_eq!(ch["schema"], *schema, "{topic}");
        assert_eq!(ch["schema_encoding"], "protobuf", "{topic}");
        assert_eq!(ch["message_encoding"], "protobuf", "{topic}");
        // The summary's statistics agree with the messages read.
        assert_eq!(s["statistics_counts"][topic], ch["count"], "{topic}");
    }
    assert_eq!(channels[&format!("/locus/{FIELD}/r3/reset")]["count"], 1);
    for f in ["default", FIELD] {
        assert!(
            s["worlds"][format!("/locus/{f}/world")]
                .as_u64()
                .unwrap_or(0)
                >= 1
        );
    }
    let mut fields: Vec<&str> = s["fields"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    fields.sort();
    assert_eq!(fields, ["default", FIELD]);
    assert_eq!(s["registered"].as_array().unwrap().len(), ROBOTS.len());
    check_foxglove(&s, &runs);

    // Every frame sent, in order, and every estimate answered, number for number.
    for run in &runs {
        let at = format!("/locus/{FIELD}/{}", run.robot_id);
        let sequences: Vec<u64> = s["frames"][format!("{at}/frame")]
            .as_array()
            .expect("frames of the robot")
            .iter()
            .filter_map(Value::as_u64)
            .collect();
        assert_eq!(sequences, run.sequences, "{at}");
        let estimates = s["estimates"][format!("{at}/estimate")]
            .as_array()
            .expect("estimates of the robot");
        assert_eq!(estimates.len(), run.estimates.len(), "{at}");
        for (got, sent) in estimates.iter().zip(&run.estimates) {
            let p = sent.pose.unwrap().pose.unwrap();
            let got: Vec<u64> = got
                .as_array()
                .unwrap()
                .iter()
                .filter_map(Value::as_u64)
                .collect();
            let want = [
                sent.sequence,
                p.x.to_bits(),
                p.y.to_bits(),
                p.theta.to_bits(),
            ];
            assert_eq!(got, want, "{at}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_with_the_recording_seed_reproduces_every_estimate_across_rotated_files() {
    let dir = temp_dir("replay");
    let mut config = recording_config(&dir, 11);
    // Small files, so the recording rotates and the replay has to continue across them.
    config.record.max_file_mb = 0.1;
    let server = TestServer::start(config).await;
    let runs = session(&server).await;
    server.stop().await.expect("server stops");
    let sent: usize = runs.iter().map(|r| r.estimates.len()).sum();

    let files = files(&dir);
    assert!(files.len() >= 2, "the recording rotated: {files:?}");
    // Every file opens on its own (fields and robots first) and all frames are there.
    let mut recorded_frames = 0;
    for f in &files {
        let s = python_summary(f);
        assert!(
            s["fields"].as_array().is_some_and(|v| v.len() == 2),
            "{f:?}"
        );
        assert_eq!(s["registered"].as_array().map(Vec::len), Some(3), "{f:?}");
        for r in ROBOTS {
            recorded_frames += s["channels"][format!("/locus/{FIELD}/{r}/frame")]["count"]
                .as_u64()
                .unwrap_or(0);
        }
    }
    assert_eq!(recorded_frames as usize, sent);
    let rec = Recording::read(&files).expect("read the recording");
    assert_eq!(rec.frames(), sent);
    assert_eq!(rec.seed(), Some(11));

    // A fresh server with the recording's seed: every estimate identical.
    let same = TestServer::start(ServerConfig {
        seed: 11,
        ..ServerConfig::default()
    })
    .await;
    let mut c = same.client().await;
    let r = replay(&mut c, &rec, Pace::AsFastAsPossible)
        .await
        .expect("replay");
    assert_eq!(r.fields[FIELD], FIELD);
    assert_eq!((r.frames, r.refused, r.robots), (sent, 0, 3));
    assert_eq!(r.compared, sent);
    assert_eq!(r.identical, sent, "{:#?}", r.per_robot);
    for d in &r.per_robot {
        assert_eq!(d.position_m.map(|s| s.max), Some(0.0), "{d:?}");
    }
    for b in &r.ball {
        assert_eq!(b.position_m.map(|s| s.max), Some(0.0), "{b:?}");
    }

    // Again on the same server: the field id is taken, the replay runs under a new one
    // seeded as the recorded one, and is still exact.
    let again = replay(&mut c, &rec, Pace::AsFastAsPossible)
        .await
        .expect("second replay");
    assert_eq!(again.fields[FIELD], format!("{FIELD}-replay-1"));
    assert_eq!(again.identical, sent);
    same.stop().await.expect("stop");

    // Another seed: the comparison sees the difference.
    let other = TestServer::start(ServerConfig {
        seed: 12,
        ..ServerConfig::default()
    })
    .await;
    let mut c = other.client().await;
    let r = replay(&mut c, &rec, Pace::AsFastAsPossible)
        .await
        .expect("replay");
    assert_eq!(r.compared, sent);
    assert!(
        r.identical < sent / 2,
        "{} of {sent} identical",
        r.identical
    );
    assert!(
        r.per_robot
            .iter()
            .any(|d| d.position_m.is_some_and(|s| s.max > 0.0)),
        "{:#?}",
        r.per_robot
    );
    other.stop().await.expect("stop");
    let _ = std::fs::remove_dir_all(&dir);
}
