//! Tokens and roles against a real server: every role × every RPC × field scope
//! (in-scope / out-of-scope field, own / other robot) with the exact status code of
//! each cell; no token and a bad token; health and reflection open with tokens.

use locus_client::proto;
use locus_client::{BearerToken, ClientError, LocusClient};
use locus_server::auth::{AuthConfig, Role, TokenEntry, hash_token};
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use std::time::{SystemTime, UNIX_EPOCH};
use tonic::Code;
use tonic::transport::Channel;

const HOME: &str = "home";
const AWAY: &str = "away";
const OWN: &str = "r1";
const OTHER: &str = "r2";

/// One token of the test config: (name, token, role, field, robots).
type TestToken = (
    &'static str,
    &'static str,
    Role,
    Option<&'static str>,
    &'static [&'static str],
);

const TOKENS: &[TestToken] = &[
    ("boss", "admin-secret", Role::Admin, None, &[]),
    ("robot-one", "robot-secret", Role::Robot, Some(HOME), &[OWN]),
    ("home-team", "team-secret", Role::Robot, Some(HOME), &[]),
    ("screen", "observer-secret", Role::Observer, None, &[]),
];

fn config() -> ServerConfig {
    let mut c = ServerConfig::from_toml(&format!(
        "[[fields]]\nid = \"{HOME}\"\npreset = \"four-legged-2005\"\n\
         [[fields]]\nid = \"{AWAY}\"\npreset = \"four-legged-2005\"\n"
    ))
    .expect("config");
    c.auth = AuthConfig {
        allow_unauthenticated: false,
        tokens: TOKENS
            .iter()
            .map(|(name, token, role, field, robots)| TokenEntry {
                name: name.to_string(),
                role: *role,
                sha256: hash_token(token),
                field: field.map(str::to_string),
                robots: robots.iter().map(|r| r.to_string()).collect(),
            })
            .collect(),
    };
    c.validate().expect("valid config");
    c
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rpc {
    CreateField,
    GetField,
    ListFields,
    DeleteField,
    RegisterRobot,
    ResetRobot,
    UnregisterRobot,
    PushFrame,
    StreamFrames,
    GetWorld,
    WatchWorld,
}

const RPCS: [Rpc; 11] = [
    Rpc::CreateField,
    Rpc::GetField,
    Rpc::ListFields,
    Rpc::DeleteField,
    Rpc::RegisterRobot,
    Rpc::ResetRobot,
    Rpc::UnregisterRobot,
    Rpc::PushFrame,
    Rpc::StreamFrames,
    Rpc::GetWorld,
    Rpc::WatchWorld,
];

/// The (field, robot) a cell aims at.
const SCOPES: [(&str, &str); 3] = [(HOME, OWN), (HOME, OTHER), (AWAY, OWN)];

/// The documented permissions (README "Security on a LAN"), written out cell by cell.
fn expected(token: &str, rpc: Rpc, field: &str, robot: &str) -> Code {
    use Rpc::*;
    let read = matches!(rpc, GetField | ListFields | GetWorld | WatchWorld);
    let manage = matches!(rpc, CreateField | DeleteField);
    let ok = match token {
        "admin-secret" => true,
        "observer-secret" => read,
        // ListFields is allowed to robots (it lists only their field).
        "robot-secret" => rpc == ListFields || (!manage && field == HOME && (read || robot == OWN)),
        "team-secret" => rpc == ListFields || (!manage && field == HOME),
        other => panic!("unknown token {other}"),
    };
    if ok { Code::Ok } else { Code::PermissionDenied }
}

fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn frame(field: &str, robot: &str, sequence: u64) -> proto::Frame {
    proto::Frame {
        field_id: field.into(),
        robot_id: robot.into(),
        sequence,
        capture_time_us: now_us(),
        odometry: Some(proto::Odometry::default()),
        ..Default::default()
    }
}

fn spec(field: &str, robot: &str) -> locus_client::RobotSpec {
    locus_client::RobotSpec {
        field_id: field.into(),
        robot_id: robot.into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl,
        ..Default::default()
    }
}

async fn channel(server: &TestServer) -> Channel {
    Channel::from_shared(server.url())
        .unwrap()
        .connect()
        .await
        .expect("connect")
}

async fn client(server: &TestServer, token: Option<&str>) -> LocusClient {
    LocusClient::with_token(
        channel(server).await,
        BearerToken::new(token).expect("token"),
    )
}

/// Puts the server into the state where the cell's call, if allowed, succeeds:
/// both robots on both fields, except the target of a RegisterRobot; no target
/// field for a CreateField.
async fn prepare(admin: &mut LocusClient, rpc: Rpc, field: &str, robot: &str) {
    if rpc == Rpc::CreateField {
        admin
            .delete_field(field)
            .await
            .expect("delete target field");
        return;
    }
    for f in [HOME, AWAY] {
        for r in [OWN, OTHER] {
            if rpc == Rpc::RegisterRobot && (f, r) == (field, robot) {
                continue;
            }
            admin.register_robot(&spec(f, r)).await.expect("register");
        }
    }
}

/// What the admin sees: every field, and every robot with its frame count and pose
/// reset state, one line each.
async fn state(admin: &mut LocusClient) -> Vec<String> {
    let mut lines = Vec::new();
    for f in admin.list_fields().await.unwrap() {
        lines.push(format!("field {} robots={}", f.field_id, f.robot_count));
        let world = admin.get_world(&f.field_id, 0).await.unwrap();
        for r in world.robots {
            lines.push(format!(
                "robot {}/{} frames={} last={} pose={:?}",
                f.field_id, r.robot_id, r.frames, r.last_sequence, r.pose
            ));
        }
    }
    lines.sort();
    lines
}

fn code<T>(r: Result<T, ClientError>) -> (Code, String) {
    match r {
        Ok(_) => (Code::Ok, String::new()),
        Err(ClientError::Status(s)) => (s.code(), s.message().to_string()),
        Err(e) => panic!("not a status: {e}"),
    }
}

/// Makes the cell's call and returns its status code; ListFields also returns the
/// fields it listed.
async fn call(c: &mut LocusClient, rpc: Rpc, field: &str, robot: &str) -> (Code, String) {
    match rpc {
        Rpc::CreateField => code(
            c.create_field(
                field,
                "four-legged-2005",
                proto::BallFusionMode::PerceptRelations,
            )
            .await,
        ),
        Rpc::GetField => code(c.get_field(field).await),
        Rpc::ListFields => match c.list_fields().await {
            Ok(fields) => {
                let mut ids: Vec<_> = fields.into_iter().map(|f| f.field_id).collect();
                ids.sort();
                (Code::Ok, ids.join(","))
            }
            Err(e) => code::<()>(Err(e)),
        },
        Rpc::DeleteField => code(c.delete_field(field).await),
        Rpc::RegisterRobot => code(c.register_robot(&spec(field, robot)).await),
        Rpc::ResetRobot => code(c.reset_robot(field, robot, None).await),
        Rpc::UnregisterRobot => code(c.unregister_robot(field, robot).await),
        Rpc::PushFrame => code(c.push_frame(frame(field, robot, 1)).await),
        Rpc::StreamFrames => {
            let stream = c.open_frame_stream().await;
            match stream {
                Ok(mut s) => code(s.exchange(frame(field, robot, 1)).await),
                Err(e) => code::<()>(Err(e)),
            }
        }
        Rpc::GetWorld => code(c.get_world(field, 0).await),
        Rpc::WatchWorld => match c.watch_world(field, 50.0, 0).await {
            Ok(mut w) => code(w.message().await.map_err(ClientError::from)),
            Err(e) => code::<()>(Err(e)),
        },
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_role_rpc_and_scope_gets_its_exact_code() {
    let mut cells = 0;
    let mut failures = Vec::new();
    for (name, token, ..) in TOKENS {
        for rpc in RPCS {
            for (field, robot) in SCOPES {
                // A fresh server per cell: allowed calls change state (DeleteField).
                let server = TestServer::start(config()).await;
                let mut admin = client(&server, Some("admin-secret")).await;
                prepare(&mut admin, rpc, field, robot).await;
                let before = state(&mut admin).await;
                let mut c = client(&server, Some(token)).await;
                let (got, detail) = call(&mut c, rpc, field, robot).await;
                let want = expected(token, rpc, field, robot);
                if got != want {
                    failures.push(format!(
                        "{name} {rpc:?} {field}/{robot}: got {got:?} ({detail}), want {want:?}"
                    ));
                }
                if rpc == Rpc::ListFields {
                    let visible = if matches!(*token, "robot-secret" | "team-secret") {
                        HOME.to_string()
                    } else {
                        format!("{AWAY},{HOME}")
                    };
                    assert_eq!(detail, visible, "{name} ListFields");
                }
                if got == Code::PermissionDenied {
                    assert!(detail.contains(name), "names the token: {detail}");
                }
                // A denied call changed nothing the admin can see.
                if want == Code::PermissionDenied {
                    assert_eq!(
                        state(&mut admin).await,
                        before,
                        "{name} {rpc:?} {field}/{robot} changed state"
                    );
                }
                server.stop().await.unwrap();
                cells += 1;
            }
        }
    }
    assert_eq!(cells, TOKENS.len() * RPCS.len() * SCOPES.len());
    assert!(
        failures.is_empty(),
        "{} wrong cells:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_token_or_a_bad_token_is_unauthenticated_on_every_rpc() {
    let server = TestServer::start(config()).await;
    let mut admin = client(&server, Some("admin-secret")).await;
    prepare(&mut admin, Rpc::ResetRobot, HOME, OWN).await;
    // The hash itself is not a token, nor is a token with a changed letter.
    let hash = hash_token("admin-secret");
    for token in [None, Some("admin-secreT"), Some(hash.as_str())] {
        let mut c = client(&server, token).await;
        for rpc in RPCS {
            let (got, detail) = call(&mut c, rpc, HOME, OWN).await;
            assert_eq!(got, Code::Unauthenticated, "{token:?} {rpc:?}: {detail}");
        }
    }
    // A header that is not `Bearer TOKEN`.
    let mut raw = proto::localization_client::LocalizationClient::new(channel(&server).await);
    let mut req = tonic::Request::new(proto::ListFieldsRequest {});
    req.metadata_mut()
        .insert("authorization", "Basic admin-secret".parse().unwrap());
    let e = raw.list_fields(req).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated, "{e:?}");
    // Nothing changed: both fields, four robots, no frames.
    assert_eq!(state(&mut admin).await.len(), 2 + 4);
    assert!(
        state(&mut admin)
            .await
            .iter()
            .all(|s| !s.contains("frames=1"))
    );
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_outside_the_scope_ends_a_strict_stream_and_is_answered_in_answer_mode() {
    let server = TestServer::start(config()).await;
    let mut admin = client(&server, Some("admin-secret")).await;
    prepare(&mut admin, Rpc::StreamFrames, HOME, OWN).await;
    let mut robot = client(&server, Some("robot-secret")).await;

    // Strict (default): own robot answered, then another robot's frame ends the stream.
    let mut s = robot.open_frame_stream().await.unwrap();
    s.exchange(frame(HOME, OWN, 1)).await.expect("own robot");
    let (got, detail) = code(s.exchange(frame(HOME, OTHER, 2)).await);
    assert_eq!(got, Code::PermissionDenied, "{detail}");
    assert!(s.next_estimate().await.is_err() || s.next_estimate().await.unwrap().is_none());

    // Answer mode: the out-of-scope frame gets a rejected estimate; the stream goes on.
    let mut raw = robot.raw().clone();
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
    req.metadata_mut()
        .insert("locus-invalid-frames", "answer".parse().unwrap());
    let mut estimates = raw.stream_frames(req).await.unwrap().into_inner();
    tx.send(frame(AWAY, OWN, 3)).await.unwrap();
    let rejected = estimates.message().await.unwrap().expect("an answer");
    let why = rejected.rejected.expect("rejected");
    assert_eq!(why.code, Code::PermissionDenied as i32, "{}", why.message);
    tx.send(frame(HOME, OWN, 4)).await.unwrap();
    let next = estimates.message().await.unwrap().expect("stream goes on");
    assert!(next.rejected.is_none() && next.pose.is_some(), "{next:?}");
    drop(tx);
    // The away field saw no frame from r1.
    let world = admin.get_world(AWAY, 0).await.unwrap();
    assert!(
        world.robots.iter().all(|r| r.frames == 0),
        "{:?}",
        world.robots
    );
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_reflection_stay_open_with_tokens_configured() {
    let server = TestServer::start(config()).await;
    let ch = channel(&server).await;
    let mut health = tonic_health::pb::health_client::HealthClient::new(ch.clone());
    let resp = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "locus.v1.Localization".into(),
        })
        .await
        .expect("health without a token")
        .into_inner();
    assert_eq!(
        resp.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    use tonic_reflection::pb::v1 as r1;
    let mut refl = r1::server_reflection_client::ServerReflectionClient::new(ch);
    let req = r1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(r1::server_reflection_request::MessageRequest::ListServices(
            String::new(),
        )),
    };
    let mut stream = refl
        .server_reflection_info(tokio_stream::iter([req]))
        .await
        .expect("reflection without a token")
        .into_inner();
    let msg = stream.message().await.unwrap().expect("an answer");
    assert!(
        format!("{msg:?}").contains("locus.v1.Localization"),
        "{msg:?}"
    );
    // ... while the service itself wants a token.
    let (got, _) = call(&mut client(&server, None).await, Rpc::ListFields, HOME, OWN).await;
    assert_eq!(got, Code::Unauthenticated);
    server.stop().await.unwrap();
}
