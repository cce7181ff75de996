//! `locus-client`: a typed async client for the Locus localization server, and the
//! pieces the `locus` command is built from: the simulator (`sim`: world and percept
//! noise, scenarios, the batch maximum-likelihood reference, reports, plots), the
//! border-line vision of the robot side (`lines`), the load generator (`load`) and the
//! replay of recordings (`replay`).

pub mod cleanup;
pub mod connection;
pub mod frames;
pub mod fuzz;
pub mod lines;
pub mod load;
pub mod noise;
pub mod proc_stat;
pub mod reconnect;
pub mod replay;
pub mod sim;

pub use connection::{BearerToken, ConnectOptions};
pub use locus_proto::v1 as proto;

use proto::localization_client::LocalizationClient;
use std::time::Duration;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Streaming;
use tonic::codegen::InterceptedService;
use tonic::transport::Channel;

/// Frames buffered on the client side of a frame stream.
const FRAME_BUFFER: usize = 64;

#[derive(Debug, Error)]
pub enum ClientError {
    #[error("invalid server URL '{url}': {reason}")]
    Url { url: String, reason: String },
    /// TLS or token options that cannot be used (a missing file, --ca with http://).
    #[error("{0}")]
    Tls(String),
    /// The causes are part of the message (repeats dropped), so `error` is not
    /// reported as a source a second time.
    #[error("cannot connect to {url}: {}", connect_cause(.error))]
    Connect {
        url: String,
        /// `host:port` of the URL, for hints.
        authority: String,
        error: tonic::transport::Error,
    },
    #[error("timed out after {timeout:?} connecting to {url}")]
    ConnectTimeout {
        url: String,
        authority: String,
        timeout: Duration,
    },
    #[error("the frame stream is closed")]
    StreamClosed,
    #[error("{0}")]
    Invalid(String),
    /// A status from the server, shown as `NOT_FOUND: message`.
    #[error("{}", status_line(.0))]
    Status(tonic::Status),
}

impl From<tonic::Status> for ClientError {
    fn from(s: tonic::Status) -> Self {
        ClientError::Status(s)
    }
}

impl ClientError {
    /// True when the server could not be reached (no connection, a timeout, or a
    /// status of UNAVAILABLE), as opposed to a server that answered with a refusal.
    pub fn is_connection_failure(&self) -> bool {
        match self {
            ClientError::Connect { .. } | ClientError::ConnectTimeout { .. } => true,
            ClientError::Status(s) => s.code() == tonic::Code::Unavailable,
            _ => false,
        }
    }

    /// True for a URL the client cannot use as given (a usage error).
    pub fn is_usage(&self) -> bool {
        matches!(self, ClientError::Url { .. } | ClientError::Tls(_))
    }

    /// A hint for the user where one helps.
    pub fn hint(&self) -> Option<String> {
        match self {
            ClientError::Connect { authority, .. }
            | ClientError::ConnectTimeout { authority, .. } => Some(format!(
                "is locus-server running on {authority}? (start it with `locus-server --listen {authority}`)"
            )),
            ClientError::Status(s) if s.code() == tonic::Code::Unavailable => {
                Some("the server went away or is overloaded: is locus-server still running?".into())
            }
            _ => None,
        }
    }
}

pub use locus_proto::code_name;

/// `NOT_FOUND: field_id: no field 'nowhere'`.
pub fn status_line(s: &tonic::Status) -> String {
    if s.message().is_empty() {
        code_name(s.code()).to_string()
    } else {
        format!("{}: {}", code_name(s.code()), s.message())
    }
}

/// The innermost causes of a transport error, repeats dropped ("tcp connect error:
/// Connection refused (os error 111)"), without tonic's generic "transport error".
fn connect_cause(e: &tonic::transport::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        let msg = err.to_string();
        if msg != "transport error" && !parts.contains(&msg) {
            parts.push(msg);
        }
        cur = err.source();
    }
    if parts.is_empty() {
        "transport error".into()
    } else {
        parts.join(": ")
    }
}

/// The URL the client connects to: `host:port` without a scheme is taken as
/// `http://host:port` (plaintext, as before TLS existed); `https://` is TLS and
/// never falls back to plaintext (`connection::ConnectOptions`).
pub fn normalize_url(url: &str) -> Result<String, ClientError> {
    let url = url.trim();
    let full = if url.contains("://") {
        url.to_string()
    } else {
        format!("http://{url}")
    };
    let scheme = full.split("://").next().unwrap_or("").to_ascii_lowercase();
    match scheme.as_str() {
        "http" => Ok(full),
        "https" => Ok(full),
        other => Err(ClientError::Url {
            url: url.into(),
            reason: format!(
                "unknown scheme '{other}' (use http://HOST:PORT, https://HOST:PORT or HOST:PORT)"
            ),
        }),
    }
}

/// A robot to register.
#[derive(Debug, Clone, Default)]
pub struct RobotSpec {
    pub field_id: String,
    pub robot_id: String,
    pub team: String,
    pub localizer: proto::LocalizerKind,
    pub initial_pose: Option<proto::PoseWithSigma>,
    /// MCL only: never use the field's modeled ball (with/without comparisons).
    pub ignore_modeled_ball: bool,
}

/// A typed client; cheap to clone (clones share one HTTP/2 connection).
#[derive(Debug, Clone)]
pub struct LocusClient {
    inner: LocalizationClient<InterceptedService<Channel, BearerToken>>,
    /// The connection, for the standard health service (open, no token).
    channel: Channel,
}

impl LocusClient {
    /// Connects to `url` (e.g. `http://127.0.0.1:50051`, or `127.0.0.1:50051`: no
    /// scheme means `http://`; `https://` verifies against the webpki roots), giving
    /// up after `timeout`; the token comes from `LOCUS_TOKEN` if set. For a CA file,
    /// client certificates or an explicit token use `ConnectOptions`.
    pub async fn connect(url: &str, timeout: Duration) -> Result<Self, ClientError> {
        ConnectOptions::new(url, timeout).connect().await
    }

    /// A client on an existing channel, without a token.
    pub fn from_channel(channel: Channel) -> Self {
        Self::with_token(channel, BearerToken::default())
    }

    /// A client on an existing channel that sends `token` with every call.
    pub fn with_token(channel: Channel, token: BearerToken) -> Self {
        Self {
            inner: LocalizationClient::with_interceptor(channel.clone(), token),
            channel,
        }
    }

    /// The connection (e.g. for the standard health service).
    pub fn channel(&self) -> Channel {
        self.channel.clone()
    }

    /// The generated client, for calls this wrapper does not cover.
    pub fn raw(&mut self) -> &mut LocalizationClient<InterceptedService<Channel, BearerToken>> {
        &mut self.inner
    }

    /// The server's answer to `grpc.health.v1.Health/Check` for the Localization
    /// service: true when it is SERVING (false while it shuts down).
    pub async fn serving(&mut self) -> Result<bool, ClientError> {
        use tonic_health::pb::health_check_response::ServingStatus;
        let mut health = tonic_health::pb::health_client::HealthClient::new(self.channel.clone());
        let request = tonic_health::pb::HealthCheckRequest {
            service: "locus.v1.Localization".into(),
        };
        let status = health.check(request).await?.into_inner().status;
        Ok(status == ServingStatus::Serving as i32)
    }

    /// Creates a field from a preset.
    pub async fn create_field(
        &mut self,
        field_id: &str,
        preset: &str,
        ball_fusion: proto::BallFusionMode,
    ) -> Result<proto::Field, ClientError> {
        self.create_field_from(
            field_id,
            proto::create_field_request::Source::Preset(preset.to_string()),
            ball_fusion,
        )
        .await
    }

    /// Creates a field from a preset or a full map.
    pub async fn create_field_from(
        &mut self,
        field_id: &str,
        source: proto::create_field_request::Source,
        ball_fusion: proto::BallFusionMode,
    ) -> Result<proto::Field, ClientError> {
        let req = proto::CreateFieldRequest {
            field_id: field_id.to_string(),
            source: Some(source),
            ball_fusion: ball_fusion as i32,
            seed_id: String::new(),
        };
        Ok(self
            .inner
            .create_field(routed(field_id, req))
            .await?
            .into_inner())
    }

    pub async fn get_field(&mut self, field_id: &str) -> Result<proto::Field, ClientError> {
        let req = proto::GetFieldRequest {
            field_id: field_id.to_string(),
        };
        Ok(self
            .inner
            .get_field(routed(field_id, req))
            .await?
            .into_inner())
    }

    pub async fn list_fields(&mut self) -> Result<Vec<proto::Field>, ClientError> {
        Ok(self
            .inner
            .list_fields(proto::ListFieldsRequest {})
            .await?
            .into_inner()
            .fields)
    }

    pub async fn delete_field(&mut self, field_id: &str) -> Result<(), ClientError> {
        let req = proto::DeleteFieldRequest {
            field_id: field_id.to_string(),
        };
        self.inner.delete_field(routed(field_id, req)).await?;
        Ok(())
    }

    pub async fn register_robot(
        &mut self,
        spec: &RobotSpec,
    ) -> Result<proto::RobotState, ClientError> {
        let req = proto::RegisterRobotRequest {
            field_id: spec.field_id.clone(),
            robot_id: spec.robot_id.clone(),
            team: spec.team.clone(),
            localizer: spec.localizer as i32,
            initial_pose: spec.initial_pose,
            ignore_modeled_ball: spec.ignore_modeled_ball,
        };
        let resp = self
            .inner
            .register_robot(routed(&spec.field_id, req))
            .await?
            .into_inner();
        resp.robot
            .ok_or_else(|| tonic::Status::internal("RegisterRobot returned no robot").into())
    }

    /// Sets a pose, or with `None` sends the robot back to global localization.
    pub async fn reset_robot(
        &mut self,
        field_id: &str,
        robot_id: &str,
        pose: Option<proto::PoseWithSigma>,
    ) -> Result<proto::RobotState, ClientError> {
        let req = proto::ResetRobotRequest {
            field_id: field_id.to_string(),
            robot_id: robot_id.to_string(),
            pose,
        };
        let resp = self
            .inner
            .reset_robot(routed(field_id, req))
            .await?
            .into_inner();
        resp.robot
            .ok_or_else(|| tonic::Status::internal("ResetRobot returned no robot").into())
    }

    pub async fn unregister_robot(
        &mut self,
        field_id: &str,
        robot_id: &str,
    ) -> Result<(), ClientError> {
        let req = proto::UnregisterRobotRequest {
            field_id: field_id.to_string(),
            robot_id: robot_id.to_string(),
        };
        self.inner.unregister_robot(routed(field_id, req)).await?;
        Ok(())
    }

    pub async fn push_frame(
        &mut self,
        frame: proto::Frame,
    ) -> Result<proto::Estimate, ClientError> {
        let field_id = frame.field_id.clone();
        Ok(self
            .inner
            .push_frame(routed(&field_id, frame))
            .await?
            .into_inner())
    }

    /// Opens a bidirectional frame stream (one Estimate per Frame, in order) without a
    /// routing key: for a client that talks to one server directly.
    pub async fn open_frame_stream(&mut self) -> Result<FrameStream, ClientError> {
        self.open_stream(tonic::Request::new(())).await
    }

    /// Opens a frame stream for the frames of `field_id`, carrying its routing key so a
    /// proxy sends it to the server that holds the field.
    pub async fn open_frame_stream_for(
        &mut self,
        field_id: &str,
    ) -> Result<FrameStream, ClientError> {
        self.open_stream(routed(field_id, ())).await
    }

    /// Opens a frame stream for `field_id` on which a frame the server refuses is
    /// answered with an Estimate whose `rejected` says why, and the stream goes on
    /// (`locus_proto::INVALID_FRAMES_HEADER: answer`); on the other streams it ends the
    /// stream with the frame's status.
    pub async fn open_lenient_frame_stream_for(
        &mut self,
        field_id: &str,
    ) -> Result<FrameStream, ClientError> {
        let mut head = routed(field_id, ());
        head.metadata_mut().insert(
            locus_proto::INVALID_FRAMES_HEADER,
            tonic::metadata::MetadataValue::from_static("answer"),
        );
        self.open_stream(head).await
    }

    /// Opens StreamFrames with the metadata of `head`.
    async fn open_stream(&mut self, head: tonic::Request<()>) -> Result<FrameStream, ClientError> {
        let (tx, rx) = mpsc::channel(FRAME_BUFFER);
        let (metadata, extensions, ()) = head.into_parts();
        let request = tonic::Request::from_parts(metadata, extensions, ReceiverStream::new(rx));
        let estimates = self.inner.stream_frames(request).await?.into_inner();
        Ok(FrameStream {
            frames: Some(tx),
            estimates,
        })
    }

    pub async fn get_world(
        &mut self,
        field_id: &str,
        particle_sample: u32,
    ) -> Result<proto::World, ClientError> {
        let req = proto::GetWorldRequest {
            field_id: field_id.to_string(),
            particle_sample,
        };
        Ok(self
            .inner
            .get_world(routed(field_id, req))
            .await?
            .into_inner())
    }

    /// A stream of world states at `rate_hz`.
    pub async fn watch_world(
        &mut self,
        field_id: &str,
        rate_hz: f64,
        particle_sample: u32,
    ) -> Result<Streaming<proto::World>, ClientError> {
        let req = proto::WatchWorldRequest {
            field_id: field_id.to_string(),
            rate_hz,
            particle_sample,
        };
        Ok(self
            .inner
            .watch_world(routed(field_id, req))
            .await?
            .into_inner())
    }
}

/// `message` with the routing key of `field_id` (`locus_proto::ROUTING_HEADER`), so a
/// proxy in front of several servers routes it to the one that holds the field. An id
/// that cannot be metadata goes without a key; the server then refuses the id itself.
fn routed<T>(field_id: &str, message: T) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    if let Ok(value) = field_id.parse() {
        request
            .metadata_mut()
            .insert(locus_proto::ROUTING_HEADER, value);
    }
    request
}

/// An open StreamFrames call: send frames, read their estimates in order.
pub struct FrameStream {
    frames: Option<mpsc::Sender<proto::Frame>>,
    estimates: Streaming<proto::Estimate>,
}

impl FrameStream {
    /// Queues one frame.
    pub async fn send(&self, frame: proto::Frame) -> Result<(), ClientError> {
        match &self.frames {
            Some(tx) => tx.send(frame).await.map_err(|_| ClientError::StreamClosed),
            None => Err(ClientError::StreamClosed),
        }
    }

    /// The next estimate; `Ok(None)` once the server ended the stream with OK.
    pub async fn next_estimate(&mut self) -> Result<Option<proto::Estimate>, ClientError> {
        Ok(self.estimates.message().await?)
    }

    /// Sends one frame and waits for its estimate.
    pub async fn exchange(&mut self, frame: proto::Frame) -> Result<proto::Estimate, ClientError> {
        self.send(frame).await?;
        self.next_estimate().await?.ok_or(ClientError::StreamClosed)
    }

    /// Ends the sending half; estimates still in flight can be read.
    pub fn finish(&mut self) {
        self.frames = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_routed_request_carries_the_field_key() {
        let r = routed("shard-7", ());
        assert_eq!(
            r.metadata().get(locus_proto::ROUTING_HEADER).unwrap(),
            "shard-7"
        );
        // An id that cannot be metadata goes without a key (the server refuses the id).
        assert!(routed("bad\nid", ()).metadata().is_empty());
    }

    #[test]
    fn urls_without_scheme_are_http_and_https_is_kept() {
        assert_eq!(
            normalize_url("127.0.0.1:50051").unwrap(),
            "http://127.0.0.1:50051"
        );
        assert_eq!(
            normalize_url("http://[::1]:50051").unwrap(),
            "http://[::1]:50051"
        );
        assert_eq!(
            normalize_url("https://robots.example:443").unwrap(),
            "https://robots.example:443"
        );
        assert!(matches!(
            normalize_url("ftp://x:1"),
            Err(ClientError::Url { .. })
        ));
        let e = ClientError::from(tonic::Status::not_found("field_id: no field 'nowhere'"));
        assert_eq!(e.to_string(), "NOT_FOUND: field_id: no field 'nowhere'");
        assert!(!e.is_connection_failure() && !e.is_usage());
    }
}
