//! The one place where domain errors become gRPC status codes.

use crate::error::LocusError;
use tonic::Status;

/// INVALID_ARGUMENT, NOT_FOUND, ALREADY_EXISTS or RESOURCE_EXHAUSTED, with the message
/// naming the offending request field.
pub fn to_status(e: LocusError) -> Status {
    let message = e.to_string();
    crate::metrics::rejected(e.reason());
    match e {
        LocusError::InvalidArgument { .. } | LocusError::Frame(_) => {
            Status::invalid_argument(message)
        }
        LocusError::NotFound(_) => Status::not_found(message),
        LocusError::AlreadyExists(_) => Status::already_exists(message),
        LocusError::ResourceExhausted(_) => Status::resource_exhausted(message),
    }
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
