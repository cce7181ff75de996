//! Generated types and service stubs of the `locus.v1` gRPC API.
//!
//! The `.proto` file (`proto/locus/v1/locus.proto`) is the documentation of every
//! message: units, frames and valid ranges.

/// The `locus.v1` package.
pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("locus.v1");
}

/// Encoded `FileDescriptorSet` of `locus.v1`, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/locus_descriptor.bin"));

/// The Foxglove schemas recordings write (`proto/foxglove/scene.proto`), so Foxglove
/// draws the robots and the ball in 3D.
pub mod foxglove {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("foxglove");
}

/// Encoded `FileDescriptorSet` of `foxglove` (and the well-known types it imports),
/// the schema data of the recordings' Foxglove channels.
pub const FOXGLOVE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/foxglove_descriptor.bin"));

pub mod codec;
pub mod convert;

/// The gRPC name of a status code, as in the .proto docs and grpcurl (`NOT_FOUND`).
pub fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match code {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}

/// gRPC metadata that names the field a call is about, so a proxy in front of several
/// servers can route every call of one field to the same server (e.g. nginx
/// `hash $http_x_locus_field consistent;`). Optional; when present, the server checks
/// that it agrees with the field the request names.
pub const ROUTING_HEADER: &str = "x-locus-field";

/// gRPC's retry pushback (the gRPC retry design A6): on a RESOURCE_EXHAUSTED that
/// waiting lifts, how many milliseconds to wait before sending again.
pub const RETRY_PUSHBACK_HEADER: &str = "grpc-retry-pushback-ms";

/// StreamFrames metadata that chooses what an invalid frame does: `end` (the default)
/// ends the stream with the frame's error status, `answer` answers it with an Estimate
/// whose `rejected` says why, and the stream goes on.
pub const INVALID_FRAMES_HEADER: &str = "locus-invalid-frames";
