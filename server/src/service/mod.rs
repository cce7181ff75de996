//! The `locus.v1.Localization` gRPC service: request checks, conversion and status
//! codes around the domain core. No filter math lives here.

pub mod convert;
mod routing;
pub mod status;

use crate::error::LocusError;
use crate::localizer::RobotSetup;
use crate::session::registry::{FieldHandle, MapSource, Registry};
use convert::*;
use locus_proto::convert::map_to_proto;
use locus_proto::v1 as pb;
use locus_proto::v1::localization_server::Localization;
use routing::RoutingKey;
use status::{missing, to_status};
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::sync::mpsc;
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};
use tracing::{Instrument, debug, info, info_span};

/// Slowest WatchWorld rate, Hz (one state every 100 s).
pub const MIN_WATCH_RATE_HZ: f64 = 0.01;

/// Estimates buffered per frame stream before the server stops reading frames.
const STREAM_BUFFER: usize = 16;

/// Microseconds since the Unix epoch.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

pub struct LocalizationService {
    registry: Arc<Registry>,
    shutdown: CancellationToken,
}

impl LocalizationService {
    /// `shutdown` ends open streams (with OK) when cancelled.
    pub fn new(registry: Arc<Registry>, shutdown: CancellationToken) -> Self {
        Self { registry, shutdown }
    }

    fn field(&self, field_id: &str) -> Result<Arc<FieldHandle>, Status> {
        lookup_field(&self.registry, field_id)
    }

    fn field_message(handle: &FieldHandle) -> pb::Field {
        pb::Field {
            field_id: handle.id.clone(),
            map: Some(map_to_proto(&handle.map)),
            ball_fusion: fusion_to_proto(handle.fusion),
            robot_count: handle.robot_count() as u32,
        }
    }

    fn particle_sample(&self, requested: u32) -> Result<usize, Status> {
        let max = self.registry.config().limits.max_particle_sample;
        if requested > max {
            return Err(to_status(LocusError::invalid(
                "particle_sample",
                format!("{requested} is more than the limit of {max}"),
            )));
        }
        Ok(requested as usize)
    }
}

/// The field with this id: INVALID_ARGUMENT for a malformed id, NOT_FOUND for an
/// unknown one.
fn lookup_field(registry: &Registry, field_id: &str) -> Result<Arc<FieldHandle>, Status> {
    registry.get(field_id).map_err(to_status)
}

/// Validates and applies one frame on an already looked-up field.
fn apply_frame(handle: &FieldHandle, frame: &pb::Frame) -> Result<pb::Estimate, Status> {
    let input = frame_from_proto(frame).map_err(to_status)?;
    let outcome = handle
        .with_session(|s| s.apply_frame(&frame.robot_id, &input, now_us()))
        .map_err(to_status)?;
    Ok(pb::Estimate {
        field_id: handle.id.clone(),
        robot_id: frame.robot_id.clone(),
        sequence: outcome.sequence,
        pose: Some(pose_estimate(&outcome.pose)),
        ball: Some(ball_estimate(&outcome.ball)),
        teammates: outcome
            .teammates
            .iter()
            .map(|(id, pose)| pb::Teammate {
                robot_id: id.clone(),
                pose: Some(pose_estimate(pose)),
            })
            .collect(),
        rejected: None,
    })
}

/// Metadata with which a StreamFrames client asks for refused frames to be answered
/// with a `rejected` Estimate instead of ending the stream.
pub const INVALID_FRAMES_HEADER: &str = "locus-invalid-frames";

/// What a frame stream does with a frame the server refuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OnInvalidFrame {
    /// End the stream with the frame's status (the default).
    End,
    /// Answer with a `rejected` Estimate and go on.
    Answer,
}

impl OnInvalidFrame {
    fn from_metadata(metadata: &tonic::metadata::MetadataMap) -> Result<Self, Status> {
        match metadata.get(INVALID_FRAMES_HEADER).map(|v| v.to_str()) {
            None => Ok(Self::End),
            Some(Ok("end")) => Ok(Self::End),
            Some(Ok("answer")) => Ok(Self::Answer),
            Some(_) => Err(Status::invalid_argument(format!(
                "{INVALID_FRAMES_HEADER}: must be 'end' or 'answer'"
            ))),
        }
    }
}

/// The Estimate that answers a refused frame on a stream that goes on.
fn rejection(frame: &pb::Frame, status: &Status) -> pb::Estimate {
    pb::Estimate {
        field_id: frame.field_id.clone(),
        robot_id: frame.robot_id.clone(),
        sequence: frame.sequence,
        rejected: Some(pb::FrameRejection {
            code: status.code() as i32,
            message: status.message().to_string(),
        }),
        ..Default::default()
    }
}

/// The status that ends a stream whose next frame could not be read: the client's
/// own cancellation passes through; a frame that could not be decoded is
/// INVALID_ARGUMENT, one over the size limit RESOURCE_EXHAUSTED — never OK.
fn unreadable_frame(status: &Status) -> Option<Status> {
    match status.code() {
        tonic::Code::Cancelled | tonic::Code::Unavailable => None,
        tonic::Code::OutOfRange | tonic::Code::ResourceExhausted => Some(
            Status::resource_exhausted(format!("frame: too large ({})", status.message())),
        ),
        _ => Some(Status::invalid_argument(format!(
            "frame: could not be decoded ({})",
            status.message()
        ))),
    }
}

type ResponseStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Localization for LocalizationService {
    async fn create_field(
        &self,
        request: Request<pb::CreateFieldRequest>,
    ) -> Result<Response<pb::Field>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let req = request.into_inner();
        route.check(&req.field_id)?;
        let fusion = fusion_from_proto(req.ball_fusion).map_err(to_status)?;
        let source = match req.source {
            Some(pb::create_field_request::Source::Preset(name)) => MapSource::Preset(name),
            Some(pb::create_field_request::Source::Map(map)) => {
                MapSource::Map(map_from_proto(map).map_err(to_status)?)
            }
            None => return Err(to_status(missing("source (preset or map)"))),
        };
        let handle = self
            .registry
            .create_field(&req.field_id, source, fusion)
            .map_err(to_status)?;
        info!(field_id = %handle.id, "field created");
        Ok(Response::new(Self::field_message(&handle)))
    }

    async fn get_field(
        &self,
        request: Request<pb::GetFieldRequest>,
    ) -> Result<Response<pb::Field>, Status> {
        RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
        let handle = self.field(&request.get_ref().field_id)?;
        Ok(Response::new(Self::field_message(&handle)))
    }

    async fn list_fields(
        &self,
        _request: Request<pb::ListFieldsRequest>,
    ) -> Result<Response<pb::ListFieldsResponse>, Status> {
        let fields = self
            .registry
            .list()
            .iter()
            .map(|h| Self::field_message(h))
            .collect();
        Ok(Response::new(pb::ListFieldsResponse { fields }))
    }

    async fn delete_field(
        &self,
        request: Request<pb::DeleteFieldRequest>,
    ) -> Result<Response<pb::DeleteFieldResponse>, Status> {
        let id = &request.get_ref().field_id;
        RoutingKey::from_metadata(request.metadata())?.check(id)?;
        self.registry.delete(id).map_err(to_status)?;
        info!(field_id = %id, "field deleted");
        Ok(Response::new(pb::DeleteFieldResponse {}))
    }

    async fn register_robot(
        &self,
        request: Request<pb::RegisterRobotRequest>,
    ) -> Result<Response<pb::RegisterRobotResponse>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let req = request.into_inner();
        route.check(&req.field_id)?;
        let handle = self.field(&req.field_id)?;
        let kind = localizer_from_proto(req.localizer).map_err(to_status)?;
        let initial = req
            .initial_pose
            .map(|p| pose_with_sigma_from_proto(p, "initial_pose"))
            .transpose()
            .map_err(to_status)?;
        let robot = handle
            .with_session(|s| {
                s.register(
                    &req.robot_id,
                    &req.team,
                    RobotSetup {
                        kind,
                        initial,
                        ignore_modeled_ball: req.ignore_modeled_ball,
                    },
                )
            })
            .map_err(to_status)?;
        info!(field_id = %handle.id, robot_id = %req.robot_id, ?kind, "robot registered");
        Ok(Response::new(pb::RegisterRobotResponse {
            robot: Some(robot_state(&handle.id, &robot)),
        }))
    }

    async fn reset_robot(
        &self,
        request: Request<pb::ResetRobotRequest>,
    ) -> Result<Response<pb::ResetRobotResponse>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let req = request.into_inner();
        route.check(&req.field_id)?;
        let handle = self.field(&req.field_id)?;
        let pose = req
            .pose
            .map(|p| pose_with_sigma_from_proto(p, "pose"))
            .transpose()
            .map_err(to_status)?;
        let robot = handle
            .with_session(|s| s.reset(&req.robot_id, pose))
            .map_err(to_status)?;
        Ok(Response::new(pb::ResetRobotResponse {
            robot: Some(robot_state(&handle.id, &robot)),
        }))
    }

    async fn unregister_robot(
        &self,
        request: Request<pb::UnregisterRobotRequest>,
    ) -> Result<Response<pb::UnregisterRobotResponse>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let req = request.into_inner();
        route.check(&req.field_id)?;
        let handle = self.field(&req.field_id)?;
        handle
            .with_session(|s| s.unregister(&req.robot_id))
            .map_err(to_status)?;
        info!(field_id = %handle.id, robot_id = %req.robot_id, "robot unregistered");
        Ok(Response::new(pb::UnregisterRobotResponse {}))
    }

    async fn push_frame(
        &self,
        request: Request<pb::Frame>,
    ) -> Result<Response<pb::Estimate>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let frame = request.into_inner();
        let _span = tracing::debug_span!(
            "push_frame",
            field_id = %frame.field_id,
            robot_id = %frame.robot_id,
            sequence = frame.sequence
        )
        .entered();
        route.check(&frame.field_id)?;
        let handle = self.field(&frame.field_id)?;
        apply_frame(&handle, &frame).map(Response::new)
    }

    type StreamFramesStream = ResponseStream<pb::Estimate>;

    async fn stream_frames(
        &self,
        request: Request<Streaming<pb::Frame>>,
    ) -> Result<Response<Self::StreamFramesStream>, Status> {
        let on_invalid = OnInvalidFrame::from_metadata(request.metadata())?;
        let route = RoutingKey::from_metadata(request.metadata())?;
        let mut inbound = request.into_inner();
        let (tx, rx) = mpsc::channel(STREAM_BUFFER);
        let registry = self.registry.clone();
        let shutdown = self.shutdown.clone();
        let task = async move {
            // The (field, robot) the first frame named; every later frame must match.
            let mut bound: Option<(Arc<FieldHandle>, String)> = None;
            loop {
                let next = tokio::select! {
                    _ = shutdown.cancelled() => break,
                    next = inbound.message() => next,
                };
                let frame = match next {
                    Ok(Some(frame)) => frame,
                    Ok(None) => break,
                    Err(status) => {
                        debug!(%status, "frame stream ended: its next frame could not be read");
                        if let Some(end) = unreadable_frame(&status) {
                            let _ = tx.send(Err(end)).await;
                        }
                        break;
                    }
                };
                let result = match &bound {
                    None => route
                        .check(&frame.field_id)
                        .and_then(|()| lookup_field(&registry, &frame.field_id))
                        .and_then(|handle| {
                            let estimate = apply_frame(&handle, &frame)?;
                            bound = Some((handle, frame.robot_id.clone()));
                            Ok(estimate)
                        }),
                    Some((handle, robot_id)) => {
                        if frame.field_id != handle.id {
                            Err(to_status(LocusError::invalid(
                                "field_id",
                                format!(
                                    "'{}' differs from this stream's field '{}'",
                                    frame.field_id, handle.id
                                ),
                            )))
                        } else if &frame.robot_id != robot_id {
                            Err(to_status(LocusError::invalid(
                                "robot_id",
                                format!(
                                    "'{}' differs from this stream's robot '{robot_id}'",
                                    frame.robot_id
                                ),
                            )))
                        } else {
                            apply_frame(handle, &frame)
                        }
                    }
                };
                let (result, end) = match result {
                    Err(status) if on_invalid == OnInvalidFrame::Answer => {
                        (Ok(rejection(&frame, &status)), false)
                    }
                    Err(status) => (Err(status), true),
                    ok => (ok, false),
                };
                if tx.send(result).await.is_err() || end {
                    break;
                }
            }
        };
        tokio::spawn(task.instrument(info_span!("stream_frames")));
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn get_world(
        &self,
        request: Request<pb::GetWorldRequest>,
    ) -> Result<Response<pb::World>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let req = request.into_inner();
        route.check(&req.field_id)?;
        let handle = self.field(&req.field_id)?;
        let n = self.particle_sample(req.particle_sample)?;
        let snapshot = handle.with_session(|s| Ok(s.world(n))).map_err(to_status)?;
        Ok(Response::new(world(&handle.id, &snapshot, now_us())))
    }

    type WatchWorldStream = ResponseStream<pb::World>;

    async fn watch_world(
        &self,
        request: Request<pb::WatchWorldRequest>,
    ) -> Result<Response<Self::WatchWorldStream>, Status> {
        let route = RoutingKey::from_metadata(request.metadata())?;
        let req = request.into_inner();
        route.check(&req.field_id)?;
        let handle = self.field(&req.field_id)?;
        let n = self.particle_sample(req.particle_sample)?;
        let max_rate = self.registry.config().limits.max_watch_rate_hz;
        // The lower bound keeps 1/rate a representable Duration (and a useful stream).
        if !req.rate_hz.is_finite() || req.rate_hz < MIN_WATCH_RATE_HZ || req.rate_hz > max_rate {
            return Err(to_status(LocusError::invalid(
                "rate_hz",
                format!(
                    "{} must be in [{MIN_WATCH_RATE_HZ}, {max_rate}]",
                    req.rate_hz
                ),
            )));
        }
        let period = Duration::from_secs_f64(1.0 / req.rate_hz);
        let (tx, rx) = mpsc::channel(4);
        let shutdown = self.shutdown.clone();
        let task = async move {
            let mut ticks = tokio::time::interval(period);
            ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tokio::select! {
                    _ = shutdown.cancelled() => break,
                    _ = tx.closed() => break,
                    _ = ticks.tick() => {}
                }
                let item = handle
                    .with_session(|s| Ok(s.world(n)))
                    .map(|w| world(&handle.id, &w, now_us()))
                    .map_err(to_status);
                let failed = item.is_err();
                if tx.send(item).await.is_err() || failed {
                    break;
                }
            }
        };
        tokio::spawn(task.instrument(info_span!("watch_world", field_id = %req.field_id)));
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}
