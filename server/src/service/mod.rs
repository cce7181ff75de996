//! The `locus.v1.Localization` gRPC service: request checks, conversion and status
//! codes around the domain core. No filter math lives here.

pub mod auth;
pub mod codec_status;
pub mod convert;
#[cfg(test)]
mod properties;
mod routing;
pub mod status;

use crate::auth::Action;
use crate::error::LocusError;
use crate::localizer::RobotSetup;
use crate::metrics::{self, OpenGauge};
use crate::record::{Event, Recorder};
use crate::refusals::Refusals;
use crate::session::queue::FrameJob;
use crate::session::registry::{FieldHandle, MapSource, Registry};
use crate::session::{FrameOutcome, WorldSnapshot};
use convert::*;
use locus_field::ids::clip;
use locus_proto::convert::map_to_proto;
use locus_proto::v1 as pb;
use locus_proto::v1::localization_server::Localization;
use routing::RoutingKey;
use status::{code_name, missing, to_status};
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::{Semaphore, mpsc, oneshot};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};
use tracing::{Instrument, debug, info, info_span};

/// Slowest WatchWorld rate, Hz (one state every 100 s).
pub const MIN_WATCH_RATE_HZ: f64 = 0.01;

/// Estimates buffered per frame stream before the server stops reading frames. They
/// wait boxed: the channel allocates its slots 32 at a time, which for an `Estimate`
/// itself (344 bytes) was 11 KiB held by every open stream.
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
    refusals: Arc<Refusals>,
    /// One permit per open WatchWorld stream (`limits.max_watchers`).
    watchers: Arc<Semaphore>,
    /// One permit per open StreamFrames stream (`limits.max_frame_streams`).
    frame_streams: Arc<Semaphore>,
    recorder: Recorder,
}

impl LocalizationService {
    /// `shutdown` ends open streams (with OK) when cancelled; `refusals` logs every
    /// refused request.
    pub fn new(
        registry: Arc<Registry>,
        shutdown: CancellationToken,
        refusals: Arc<Refusals>,
    ) -> Self {
        let limits = &registry.config().limits;
        let watchers = Arc::new(Semaphore::new(limits.max_watchers));
        let frame_streams = Arc::new(Semaphore::new(limits.max_frame_streams));
        Self {
            registry,
            shutdown,
            refusals,
            watchers,
            frame_streams,
            recorder: Recorder::off(),
        }
    }

    /// Records what the service applies (see `record`).
    pub(crate) fn recording(mut self, recorder: Recorder) -> Self {
        self.recorder = recorder;
        self
    }

    /// Logs a refused request (see `refusals`) and passes its status on.
    fn refused(
        &self,
        rpc: &str,
        field: &str,
        robot: &str,
        peer: Option<std::net::SocketAddr>,
        status: Status,
    ) -> Status {
        self.refusals
            .request_refused(rpc, field, robot, peer, &status);
        status
    }

    fn field(&self, field_id: &str) -> Result<Arc<FieldHandle>, Status> {
        lookup_field(&self.registry, field_id)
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

/// A field as CreateField, GetField and ListFields (and the HTTP monitor) report it.
pub(crate) fn field_message(handle: &FieldHandle) -> pb::Field {
    pb::Field {
        field_id: handle.id.clone(),
        map: Some(map_to_proto(&handle.map)),
        ball_fusion: fusion_to_proto(handle.fusion),
        robot_count: handle.robot_count() as u32,
    }
}

/// Every field, as ListFields (and the HTTP monitor) report them.
pub(crate) fn fields_message(registry: &Registry) -> pb::ListFieldsResponse {
    let fields = registry.list().iter().map(|h| field_message(h)).collect();
    pb::ListFieldsResponse { fields }
}

/// The World of a field with up to `particles` particles per filter: what GetWorld
/// answers, WatchWorld streams and the HTTP monitor's feed sends.
pub(crate) fn world_message(
    handle: &FieldHandle,
    particles: usize,
) -> Result<pb::World, LocusError> {
    let snapshot: WorldSnapshot = handle.with_session(|s| Ok(s.world(particles)))?;
    Ok(world(&handle.id, &snapshot, now_us()))
}

/// The field with this id: INVALID_ARGUMENT for a malformed id, NOT_FOUND for an
/// unknown one.
fn lookup_field(registry: &Registry, field_id: &str) -> Result<Arc<FieldHandle>, Status> {
    registry.get(field_id).map_err(to_status)
}

/// Validates and applies one frame on an already looked-up field, counted in the
/// frame metrics. The frame is applied by the compute pool, not on this I/O thread;
/// a full field queue answers RESOURCE_EXHAUSTED at once.
async fn apply_frame(
    handle: &Arc<FieldHandle>,
    frame: &pb::Frame,
    recorder: &Recorder,
) -> Result<pb::Estimate, Status> {
    let started = Instant::now();
    let result = estimate_frame(handle, frame, recorder).await;
    metrics::frame(&handle.id, code_name(&result), started.elapsed());
    result
}

/// A frame refused before it reached a field's session (unknown field, or a stream's
/// field or robot changed), counted in the frame metrics under `field`.
fn refused_frame(field: &str, status: Status) -> Status {
    metrics::frame(field, code_name::<()>(&Err(status.clone())), Duration::ZERO);
    status
}

/// An applied frame is recorded on the compute thread while the session is locked,
/// so recordings keep the order of applying.
async fn estimate_frame(
    handle: &Arc<FieldHandle>,
    frame: &pb::Frame,
    recorder: &Recorder,
) -> Result<pb::Estimate, Status> {
    let input = frame_from_proto(frame).map_err(to_status)?;
    let (tx, rx) = oneshot::channel();
    let field_id = handle.id.clone();
    let robot_id = frame.robot_id.clone();
    let recorded = recorder.is_on().then(|| (recorder.clone(), frame.clone()));
    let done = move |outcome: Result<FrameOutcome, LocusError>| {
        let estimate = outcome.map(|outcome| pb::Estimate {
            field_id,
            robot_id,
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
        });
        if let (Ok(estimate), Some((recorder, frame))) = (&estimate, recorded) {
            recorder.record(|| Event::Frame {
                frame: Box::new(frame),
                estimate: Box::new(estimate.clone()),
            });
        }
        // The caller may have gone (client cancelled): nothing to answer then.
        let _ = tx.send(estimate);
    };
    handle
        .submit(FrameJob {
            robot_id: frame.robot_id.clone(),
            input,
            receive_time_us: now_us(),
            done: Box::new(done),
        })
        .map_err(to_status)?;
    match rx.await {
        Ok(estimate) => estimate.map_err(to_status),
        // Dropped unanswered: the server is stopping.
        Err(_) => Err(Status::unavailable("server is shutting down")),
    }
}

pub use locus_proto::INVALID_FRAMES_HEADER;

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
            retry_pushback_ms: status
                .metadata()
                .get(locus_proto::RETRY_PUSHBACK_HEADER)
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
        }),
        ..Default::default()
    }
}

/// The status that ends a stream whose next frame could not be read: the client's
/// own cancellation passes through; a frame that could not be decoded is
/// INVALID_ARGUMENT, one over the size limit RESOURCE_EXHAUSTED — never OK.
fn unreadable_frame(status: &Status) -> Option<Status> {
    let end = match status.code() {
        tonic::Code::Cancelled | tonic::Code::Unavailable => None,
        tonic::Code::OutOfRange | tonic::Code::ResourceExhausted => Some(
            Status::resource_exhausted(format!("frame: too large ({})", status.message())),
        ),
        _ => Some(Status::invalid_argument(format!(
            "frame: could not be decoded ({})",
            status.message()
        ))),
    };
    if end.is_some() {
        metrics::rejected("unreadable_frame");
    }
    end
}

type ResponseStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Localization for LocalizationService {
    async fn create_field(
        &self,
        request: Request<pb::CreateFieldRequest>,
    ) -> Result<Response<pb::Field>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), String::new())
        };
        let result = async move {
            auth::authorize(
                &request,
                Action::ManageFields,
                &request.get_ref().field_id,
                None,
            )?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let req = request.into_inner();
            let fusion = fusion_from_proto(req.ball_fusion).map_err(to_status)?;
            let source = match req.source {
                Some(pb::create_field_request::Source::Preset(name)) => MapSource::Preset(name),
                Some(pb::create_field_request::Source::Map(map)) => {
                    MapSource::Map(map_from_proto(map).map_err(to_status)?)
                }
                None => return Err(to_status(missing("source (preset or map)"))),
            };
            let seed_id = if req.seed_id.is_empty() {
                &req.field_id
            } else {
                &req.seed_id
            };
            let handle = self
                .registry
                .create_field_seeded(&req.field_id, seed_id, source, fusion)
                .map_err(to_status)?;
            self.recorder.field(&handle);
            info!(field_id = %handle.id, "field created");
            Ok(Response::new(field_message(&handle)))
        }
        .await;
        result.map_err(|s| self.refused("CreateField", &field, &robot, peer, s))
    }

    async fn get_field(
        &self,
        request: Request<pb::GetFieldRequest>,
    ) -> Result<Response<pb::Field>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), String::new())
        };
        let result = async move {
            auth::authorize(&request, Action::Read, &request.get_ref().field_id, None)?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let handle = self.field(&request.get_ref().field_id)?;
            Ok(Response::new(field_message(&handle)))
        }
        .await;
        result.map_err(|s| self.refused("GetField", &field, &robot, peer, s))
    }

    async fn list_fields(
        &self,
        request: Request<pb::ListFieldsRequest>,
    ) -> Result<Response<pb::ListFieldsResponse>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = (String::new(), String::new());
        let result = async move {
            // Every caller may list; a robot token sees only its own field.
            let caller = auth::principal(&request)?;
            let fields = self
                .registry
                .list()
                .iter()
                .filter(|h| caller.may(Action::Read, &h.id, None).is_ok())
                .map(|h| field_message(h))
                .collect();
            Ok(Response::new(pb::ListFieldsResponse { fields }))
        }
        .await;
        result.map_err(|s| self.refused("ListFields", &field, &robot, peer, s))
    }

    async fn delete_field(
        &self,
        request: Request<pb::DeleteFieldRequest>,
    ) -> Result<Response<pb::DeleteFieldResponse>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), String::new())
        };
        let result = async move {
            auth::authorize(
                &request,
                Action::ManageFields,
                &request.get_ref().field_id,
                None,
            )?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let id = &request.get_ref().field_id;
            self.registry.delete(id).map_err(to_status)?;
            self.recorder
                .record(|| Event::FieldDeleted(request.get_ref().clone()));
            info!(field_id = %id, "field deleted");
            Ok(Response::new(pb::DeleteFieldResponse {}))
        }
        .await;
        result.map_err(|s| self.refused("DeleteField", &field, &robot, peer, s))
    }

    async fn register_robot(
        &self,
        request: Request<pb::RegisterRobotRequest>,
    ) -> Result<Response<pb::RegisterRobotResponse>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), r.robot_id.clone())
        };
        let result = async move {
            let r = request.get_ref();
            auth::authorize(&request, Action::DriveRobot, &r.field_id, Some(&r.robot_id))?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let req = request.into_inner();
            let handle = self.field(&req.field_id)?;
            let kind = localizer_from_proto(req.localizer).map_err(to_status)?;
            let initial = req
                .initial_pose
                .map(|p| pose_with_sigma_from_proto(p, "initial_pose"))
                .transpose()
                .map_err(to_status)?;
            let slot = self.registry.reserve_robot().map_err(to_status)?;
            let robot = handle
                .with_session(|s| {
                    let robot = s.register(
                        &req.robot_id,
                        &req.team,
                        RobotSetup {
                            kind,
                            initial,
                            ignore_modeled_ball: req.ignore_modeled_ball,
                        },
                    )?;
                    self.recorder.record(|| Event::Registered(req.clone()));
                    Ok(robot)
                })
                .map_err(to_status)?;
            slot.keep();
            debug!(field_id = %handle.id, robot_id = %req.robot_id, ?kind, "robot registered");
            Ok(Response::new(pb::RegisterRobotResponse {
                robot: Some(robot_state(&handle.id, &robot)),
            }))
        }
        .await;
        result.map_err(|s| self.refused("RegisterRobot", &field, &robot, peer, s))
    }

    async fn reset_robot(
        &self,
        request: Request<pb::ResetRobotRequest>,
    ) -> Result<Response<pb::ResetRobotResponse>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), r.robot_id.clone())
        };
        let result = async move {
            let r = request.get_ref();
            auth::authorize(&request, Action::DriveRobot, &r.field_id, Some(&r.robot_id))?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let req = request.into_inner();
            let handle = self.field(&req.field_id)?;
            let pose = req
                .pose
                .map(|p| pose_with_sigma_from_proto(p, "pose"))
                .transpose()
                .map_err(to_status)?;
            let robot = handle
                .with_session(|s| {
                    let robot = s.reset(&req.robot_id, pose)?;
                    self.recorder.record(|| Event::Reset(req.clone()));
                    Ok(robot)
                })
                .map_err(to_status)?;
            Ok(Response::new(pb::ResetRobotResponse {
                robot: Some(robot_state(&handle.id, &robot)),
            }))
        }
        .await;
        result.map_err(|s| self.refused("ResetRobot", &field, &robot, peer, s))
    }

    async fn unregister_robot(
        &self,
        request: Request<pb::UnregisterRobotRequest>,
    ) -> Result<Response<pb::UnregisterRobotResponse>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), r.robot_id.clone())
        };
        let result = async move {
            let r = request.get_ref();
            auth::authorize(&request, Action::DriveRobot, &r.field_id, Some(&r.robot_id))?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let req = request.into_inner();
            let handle = self.field(&req.field_id)?;
            handle
                .with_session(|s| {
                    s.unregister(&req.robot_id)?;
                    self.recorder.record(|| Event::Unregistered(req.clone()));
                    Ok(())
                })
                .map_err(to_status)?;
            self.registry.release_robots(1);
            debug!(field_id = %handle.id, robot_id = %req.robot_id, "robot unregistered");
            Ok(Response::new(pb::UnregisterRobotResponse {}))
        }
        .await;
        result.map_err(|s| self.refused("UnregisterRobot", &field, &robot, peer, s))
    }

    async fn push_frame(
        &self,
        request: Request<pb::Frame>,
    ) -> Result<Response<pb::Estimate>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), r.robot_id.clone())
        };
        let result = async move {
            let f = request.get_ref();
            auth::authorize(&request, Action::DriveRobot, &f.field_id, Some(&f.robot_id))?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let frame = request.into_inner();
            let span = tracing::debug_span!(
                "push_frame",
                field_id = %frame.field_id,
                robot_id = %frame.robot_id,
                sequence = frame.sequence
            );
            let handle = self
                .field(&frame.field_id)
                .map_err(|s| refused_frame("", s))?;
            apply_frame(&handle, &frame, &self.recorder)
                .instrument(span)
                .await
                .map(Response::new)
        }
        .await;
        result.map_err(|s| self.refused("PushFrame", &field, &robot, peer, s))
    }

    type StreamFramesStream = ResponseStream<pb::Estimate>;

    async fn stream_frames(
        &self,
        request: Request<Streaming<pb::Frame>>,
    ) -> Result<Response<Self::StreamFramesStream>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = (String::new(), String::new());
        let result = async move {
            // Checked frame by frame: the first frame names the stream's field and robot.
            let caller = auth::principal(&request)?;
            let route = RoutingKey::from_metadata(request.metadata())?;
            let on_invalid = OnInvalidFrame::from_metadata(request.metadata())?;
            let slot = self
                .frame_streams
                .clone()
                .try_acquire_owned()
                .map_err(|_| {
                    to_status(LocusError::Overloaded(format!(
                        "server already has {} frame streams open, the limit",
                        self.registry.config().limits.max_frame_streams
                    )))
                })?;
            let mut inbound = request.into_inner();
            let (tx, rx) = mpsc::channel(STREAM_BUFFER);
            let registry = self.registry.clone();
            let recorder = self.recorder.clone();
            let shutdown = self.shutdown.clone();
            let refusals = self.refusals.clone();
            let task = async move {
                // Held while the stream is open.
                let _slot = slot;
                let _open = OpenGauge::stream();
                // The (field, robot) the first frame named; every later frame must match.
                let mut bound: Option<(Arc<FieldHandle>, String)> = None;
                loop {
                    let on_delete = bound.as_ref().map(|(handle, _)| handle.on_delete());
                    let field_deleted = async {
                        match &on_delete {
                            Some(token) => token.cancelled().await,
                            None => std::future::pending().await,
                        }
                    };
                    let next = tokio::select! {
                        _ = shutdown.cancelled() => break,
                        () = field_deleted => {
                            if let Some((handle, _)) = &bound {
                                let _ = tx.send(Err(to_status(handle.deleted_error()))).await;
                            }
                            break;
                        }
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
                    let allowed = caller
                        .may(Action::DriveRobot, &frame.field_id, Some(&frame.robot_id))
                        .map_err(auth::denied);
                    // The field this frame goes to, once the checks passed.
                    let target = allowed.and_then(|()| match &bound {
                        None => route
                            .check(&frame.field_id)
                            .and_then(|()| lookup_field(&registry, &frame.field_id))
                            .map_err(|s| refused_frame("", s)),
                        Some((handle, robot_id)) => {
                            let refused = |e| Err(refused_frame(&handle.id, to_status(e)));
                            if frame.field_id != handle.id {
                                refused(LocusError::invalid(
                                    "field_id",
                                    format!(
                                        "'{}' differs from this stream's field '{}'",
                                        clip(&frame.field_id),
                                        handle.id
                                    ),
                                ))
                            } else if &frame.robot_id != robot_id {
                                refused(LocusError::invalid(
                                    "robot_id",
                                    format!(
                                        "'{}' differs from this stream's robot '{robot_id}'",
                                        clip(&frame.robot_id)
                                    ),
                                ))
                            } else {
                                Ok(handle.clone())
                            }
                        }
                    });
                    let result = match target {
                        Ok(handle) => {
                            let result = apply_frame(&handle, &frame, &recorder).await;
                            // The first applied frame binds the stream.
                            if result.is_ok() && bound.is_none() {
                                bound = Some((handle, frame.robot_id.clone()));
                            }
                            result
                        }
                        Err(status) => Err(status),
                    };
                    if let Err(status) = &result {
                        refusals.request_refused(
                            "StreamFrames",
                            &frame.field_id,
                            &frame.robot_id,
                            peer,
                            status,
                        );
                    }
                    let (result, end) = match result {
                        Err(status) if on_invalid == OnInvalidFrame::Answer => {
                            (Ok(rejection(&frame, &status)), false)
                        }
                        Err(status) => (Err(status), true),
                        ok => (ok, false),
                    };
                    if tx.send(result.map(Box::new)).await.is_err() || end {
                        break;
                    }
                }
            };
            tokio::spawn(task.instrument(info_span!("stream_frames")));
            let stream: Self::StreamFramesStream =
                Box::pin(ReceiverStream::new(rx).map(|answer| answer.map(|estimate| *estimate)));
            Ok(Response::new(stream))
        }
        .await;
        result.map_err(|s| self.refused("StreamFrames", &field, &robot, peer, s))
    }

    async fn get_world(
        &self,
        request: Request<pb::GetWorldRequest>,
    ) -> Result<Response<pb::World>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), String::new())
        };
        let result = async move {
            auth::authorize(&request, Action::Read, &request.get_ref().field_id, None)?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let req = request.into_inner();
            let handle = self.field(&req.field_id)?;
            let n = self.particle_sample(req.particle_sample)?;
            world_message(&handle, n)
                .map(Response::new)
                .map_err(to_status)
        }
        .await;
        result.map_err(|s| self.refused("GetWorld", &field, &robot, peer, s))
    }

    type WatchWorldStream = ResponseStream<pb::World>;

    async fn watch_world(
        &self,
        request: Request<pb::WatchWorldRequest>,
    ) -> Result<Response<Self::WatchWorldStream>, Status> {
        let peer = request.remote_addr();
        let (field, robot) = {
            let r = request.get_ref();
            (r.field_id.clone(), String::new())
        };
        let result = async move {
            auth::authorize(&request, Action::Read, &request.get_ref().field_id, None)?;
            RoutingKey::from_metadata(request.metadata())?.check(&request.get_ref().field_id)?;
            let req = request.into_inner();
            let handle = self.field(&req.field_id)?;
            let n = self.particle_sample(req.particle_sample)?;
            let max_rate = self.registry.config().limits.max_watch_rate_hz;
            // The lower bound keeps 1/rate a representable Duration (and a useful stream).
            if !req.rate_hz.is_finite() || req.rate_hz < MIN_WATCH_RATE_HZ || req.rate_hz > max_rate
            {
                return Err(to_status(LocusError::invalid(
                    "rate_hz",
                    format!(
                        "{} must be in [{MIN_WATCH_RATE_HZ}, {max_rate}]",
                        req.rate_hz
                    ),
                )));
            }
            let period = Duration::from_secs_f64(1.0 / req.rate_hz);
            let watcher = self.watchers.clone().try_acquire_owned().map_err(|_| {
                to_status(LocusError::ResourceExhausted(format!(
                    "server already has {} WatchWorld streams open, the limit",
                    self.registry.config().limits.max_watchers
                )))
            })?;
            let (tx, rx) = mpsc::channel(4);
            let shutdown = self.shutdown.clone();
            let task = async move {
                // Held while the stream is open.
                let _watcher = watcher;
                let _open = OpenGauge::watcher("grpc");
                let mut ticks = tokio::time::interval(period);
                ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let on_delete = handle.on_delete();
                loop {
                    tokio::select! {
                        _ = shutdown.cancelled() => break,
                        _ = tx.closed() => break,
                        () = on_delete.cancelled() => {
                            let _ = tx.send(Err(to_status(handle.deleted_error()))).await;
                            break;
                        }
                        _ = ticks.tick() => {}
                    }
                    let item = world_message(&handle, n).map_err(to_status);
                    let failed = item.is_err();
                    if tx.send(item).await.is_err() || failed {
                        break;
                    }
                }
            };
            tokio::spawn(task.instrument(info_span!("watch_world", field_id = %req.field_id)));
            let stream: Self::WatchWorldStream = Box::pin(ReceiverStream::new(rx));
            Ok(Response::new(stream))
        }
        .await;
        result.map_err(|s| self.refused("WatchWorld", &field, &robot, peer, s))
    }
}
