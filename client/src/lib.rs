//! `locus-client`: a typed async client for the Locus localization server, and the
//! pieces the `locus` command is built from (load generator, later the simulator and
//! the border-line vision).

pub mod frames;
pub mod lines;
pub mod load;
pub mod noise;
pub mod sim;

pub use locus_proto::v1 as proto;

use proto::localization_client::LocalizationClient;
use std::time::Duration;
use thiserror::Error;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Streaming;
use tonic::transport::{Channel, Endpoint};

/// Frames buffered on the client side of a frame stream.
const FRAME_BUFFER: usize = 64;

#[derive(Debug, Error)]
pub enum ClientError {
    #[error("invalid server URL '{url}': {reason}")]
    Url { url: String, reason: String },
    #[error("cannot connect to {url}: {source}")]
    Connect {
        url: String,
        #[source]
        source: tonic::transport::Error,
    },
    #[error("timed out after {timeout:?} connecting to {url}")]
    ConnectTimeout { url: String, timeout: Duration },
    #[error("the frame stream is closed")]
    StreamClosed,
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Status(#[from] tonic::Status),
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
    inner: LocalizationClient<Channel>,
}

impl LocusClient {
    /// Connects to `url` (e.g. `http://127.0.0.1:50051`), giving up after `timeout`.
    pub async fn connect(url: &str, timeout: Duration) -> Result<Self, ClientError> {
        let endpoint = Endpoint::from_shared(url.to_string())
            .map_err(|e| ClientError::Url {
                url: url.to_string(),
                reason: e.to_string(),
            })?
            .connect_timeout(timeout)
            .tcp_nodelay(true);
        let channel = tokio::time::timeout(timeout, endpoint.connect())
            .await
            .map_err(|_| ClientError::ConnectTimeout {
                url: url.to_string(),
                timeout,
            })?
            .map_err(|source| ClientError::Connect {
                url: url.to_string(),
                source,
            })?;
        Ok(Self::from_channel(channel))
    }

    pub fn from_channel(channel: Channel) -> Self {
        Self {
            inner: LocalizationClient::new(channel),
        }
    }

    /// The generated client, for calls this wrapper does not cover.
    pub fn raw(&mut self) -> &mut LocalizationClient<Channel> {
        &mut self.inner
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
        };
        Ok(self.inner.create_field(req).await?.into_inner())
    }

    pub async fn get_field(&mut self, field_id: &str) -> Result<proto::Field, ClientError> {
        let req = proto::GetFieldRequest {
            field_id: field_id.to_string(),
        };
        Ok(self.inner.get_field(req).await?.into_inner())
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
        self.inner.delete_field(req).await?;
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
        let resp = self.inner.register_robot(req).await?.into_inner();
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
        let resp = self.inner.reset_robot(req).await?.into_inner();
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
        self.inner.unregister_robot(req).await?;
        Ok(())
    }

    pub async fn push_frame(
        &mut self,
        frame: proto::Frame,
    ) -> Result<proto::Estimate, ClientError> {
        Ok(self.inner.push_frame(frame).await?.into_inner())
    }

    /// Opens a bidirectional frame stream (one Estimate per Frame, in order).
    pub async fn open_frame_stream(&mut self) -> Result<FrameStream, ClientError> {
        let (tx, rx) = mpsc::channel(FRAME_BUFFER);
        let estimates = self
            .inner
            .stream_frames(ReceiverStream::new(rx))
            .await?
            .into_inner();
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
        Ok(self.inner.get_world(req).await?.into_inner())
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
        Ok(self.inner.watch_world(req).await?.into_inner())
    }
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
