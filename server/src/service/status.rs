//! The one place where domain errors become gRPC status codes.

use crate::error::LocusError;
use tonic::Status;

/// Longest status message sent, in bytes: client strings inside are already clipped
/// (`locus_field::ids::clip`); this is the backstop that keeps `grpc-message` small.
pub const MAX_STATUS_MESSAGE: usize = 512;

/// INVALID_ARGUMENT, NOT_FOUND, ALREADY_EXISTS, RESOURCE_EXHAUSTED or
/// FAILED_PRECONDITION, with the message naming the offending request field.
pub fn to_status(e: LocusError) -> Status {
    let mut message = e.to_string();
    if message.len() > MAX_STATUS_MESSAGE {
        let mut end = MAX_STATUS_MESSAGE;
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        message.truncate(end);
        message.push('…');
    }
    crate::metrics::rejected(e.reason());
    match e {
        LocusError::InvalidArgument { .. } | LocusError::Frame(_) => {
            Status::invalid_argument(message)
        }
        LocusError::NotFound(_) => Status::not_found(message),
        LocusError::AlreadyExists(_) => Status::already_exists(message),
        LocusError::ResourceExhausted(_) => Status::resource_exhausted(message),
        LocusError::Overloaded(_) => {
            with_retry_pushback(Status::resource_exhausted(message), OVERLOAD_PUSHBACK)
        }
        LocusError::FailedPrecondition(_) => Status::failed_precondition(message),
    }
}

/// How long a client should wait before it sends again what an overloaded server
/// refused: a few fusion passes, in which a full queue drains.
pub const OVERLOAD_PUSHBACK: std::time::Duration = std::time::Duration::from_millis(20);

/// `status` with gRPC's retry pushback (`grpc-retry-pushback-ms`, the gRPC retry
/// design A6): the refusal is temporary, and retrying after `after` is welcome. Clients
/// without it treat a RESOURCE_EXHAUSTED as final.
pub fn with_retry_pushback(mut status: Status, after: std::time::Duration) -> Status {
    if let Ok(v) = after.as_millis().to_string().parse() {
        status
            .metadata_mut()
            .insert(locus_proto::RETRY_PUSHBACK_HEADER, v);
    }
    status
}

/// A required message field was absent.
pub fn missing(field: &str) -> LocusError {
    LocusError::invalid(field, "is required")
}

/// The gRPC code name of a result, as the `code` label of `locus_frames_total` spells it.
pub fn code_name<T>(result: &Result<T, Status>) -> &'static str {
    use tonic::Code::*;
    let Err(status) = result else { return "ok" };
    match status.code() {
        Ok => "ok",
        Cancelled => "cancelled",
        Unknown => "unknown",
        InvalidArgument => "invalid_argument",
        DeadlineExceeded => "deadline_exceeded",
        NotFound => "not_found",
        AlreadyExists => "already_exists",
        PermissionDenied => "permission_denied",
        ResourceExhausted => "resource_exhausted",
        FailedPrecondition => "failed_precondition",
        Aborted => "aborted",
        OutOfRange => "out_of_range",
        Unimplemented => "unimplemented",
        Internal => "internal",
        Unavailable => "unavailable",
        DataLoss => "data_loss",
        Unauthenticated => "unauthenticated",
    }
}
