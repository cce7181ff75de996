//! The routing key a proxy shards fields by (`x-locus-field` metadata), through a real
//! server: absent or matching it changes nothing; one that names another field than
//! the request is INVALID_ARGUMENT naming the key, and the request changes nothing.

use locus_client::proto;
use locus_proto::ROUTING_HEADER;
use locus_server::config::ServerConfig;
use locus_tests::TestServer;
use tonic::Code;
use tonic::Request;

fn keyed<T>(key: &str, message: T) -> Request<T> {
    let mut request = Request::new(message);
    request
        .metadata_mut()
        .insert(ROUTING_HEADER, key.parse().unwrap());
    request
}

fn frame(field: &str, sequence: u64) -> proto::Frame {
    proto::Frame {
        field_id: field.into(),
        robot_id: "r1".into(),
        sequence,
        capture_time_us: sequence * 33_333,
        ..Default::default()
    }
}

fn assert_routing_error(status: &tonic::Status) {
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().starts_with(ROUTING_HEADER),
        "{:?} should name {ROUTING_HEADER}",
        status.message()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_routing_key_must_name_the_field_of_the_request() {
    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = server.client().await;
    for id in ["a", "b"] {
        client
            .create_field(
                id,
                "four-legged-2005",
                proto::BallFusionMode::PerceptRelations,
            )
            .await
            .unwrap();
    }
    let raw = client.raw();

    // Unary calls: the matching key passes, another field's key is refused.
    let get = |field: &str| proto::GetFieldRequest {
        field_id: field.into(),
    };
    assert_eq!(
        raw.get_field(keyed("a", get("a")))
            .await
            .unwrap()
            .into_inner()
            .field_id,
        "a"
    );
    assert_routing_error(&raw.get_field(keyed("b", get("a"))).await.unwrap_err());
    let register = proto::RegisterRobotRequest {
        field_id: "a".into(),
        robot_id: "r1".into(),
        team: "blue".into(),
        localizer: proto::LocalizerKind::Mcl as i32,
        ..Default::default()
    };
    assert_routing_error(
        &raw.register_robot(keyed("b", register.clone()))
            .await
            .unwrap_err(),
    );
    // The refused registration changed nothing: neither field has a robot.
    for id in ["a", "b"] {
        let world = raw
            .get_world(proto::GetWorldRequest {
                field_id: id.into(),
                particle_sample: 0,
            })
            .await
            .unwrap()
            .into_inner();
        assert!(world.robots.is_empty(), "{id}: {:?}", world.robots);
    }
    raw.register_robot(keyed("a", register)).await.unwrap();
    assert_routing_error(&raw.push_frame(keyed("b", frame("a", 1))).await.unwrap_err());
    let estimate = raw
        .push_frame(keyed("a", frame("a", 1)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(estimate.sequence, 1);
    assert_routing_error(
        &raw.delete_field(keyed(
            "a",
            proto::DeleteFieldRequest {
                field_id: "b".into(),
            },
        ))
        .await
        .unwrap_err(),
    );
    // ListFields names no field: any key is fine.
    let fields = raw
        .list_fields(keyed("zzz", proto::ListFieldsRequest {}))
        .await
        .unwrap()
        .into_inner()
        .fields;
    assert_eq!(fields.iter().filter(|f| f.field_id != "default").count(), 2);

    // A stream keyed for `b` whose first frame is on `a` ends with INVALID_ARGUMENT.
    let frames = tokio_stream::iter(vec![frame("a", 2)]);
    let mut estimates = raw
        .stream_frames(keyed("b", frames))
        .await
        .unwrap()
        .into_inner();
    let end = estimates.message().await.unwrap_err();
    assert_routing_error(&end);
    // A stream keyed for `a` is answered, and the refused frame above changed nothing.
    let frames = tokio_stream::iter(vec![frame("a", 2)]);
    let mut estimates = raw
        .stream_frames(keyed("a", frames))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(estimates.message().await.unwrap().unwrap().sequence, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_client_library_sends_the_key_of_the_field_it_names() {
    // Every library call on a field goes through (its key matches), and a stream opened
    // for a field carries that field's key: a frame of another field on it is refused
    // as a routing error, not as an unknown robot.
    let server = TestServer::start(ServerConfig::default()).await;
    let mut client = server.client().await;
    client
        .create_field(
            "k",
            "four-legged-2005",
            proto::BallFusionMode::PerceptRelations,
        )
        .await
        .unwrap();
    client.get_field("k").await.unwrap();
    client
        .register_robot(&locus_client::RobotSpec {
            field_id: "k".into(),
            robot_id: "r1".into(),
            team: "blue".into(),
            localizer: proto::LocalizerKind::Mcl,
            ..Default::default()
        })
        .await
        .unwrap();
    let mut stream = client.open_frame_stream_for("k").await.unwrap();
    assert_eq!(stream.exchange(frame("k", 1)).await.unwrap().sequence, 1);
    // The stream's key is `k`: a frame on another field is refused as a routing error.
    client
        .create_field(
            "other",
            "four-legged-2005",
            proto::BallFusionMode::PerceptRelations,
        )
        .await
        .unwrap();
    let mut keyed_stream = client.open_frame_stream_for("k").await.unwrap();
    let mut other = frame("other", 1);
    other.robot_id = "r9".into();
    match keyed_stream.exchange(other).await {
        Err(locus_client::ClientError::Status(s)) => assert_routing_error(&s),
        other => panic!("expected a routing error, got {other:?}"),
    }
    assert!(client.serving().await.unwrap());
    client.delete_field("k").await.unwrap();
}
