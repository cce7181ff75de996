//! The protobuf codec of every `locus.v1` call, with small per-call buffers.
//!
//! Why: tonic's default codec gives each call (each open frame stream) an 8 KiB encode
//! and an 8 KiB decode buffer, while a frame or an estimate is a few hundred bytes; on
//! a server holding thousands of robot streams that was most of a robot's memory. The
//! buffers still grow for a larger message (a 64-percept frame, a busy World).

use tonic::codec::{BufferSettings, Codec};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

/// Initial encode and decode buffer of one call, bytes.
pub const CALL_BUFFER_BYTES: usize = 1024;

/// Encoded bytes after which a streaming call's encoder yields (tonic's default).
const YIELD_THRESHOLD_BYTES: usize = 32 * 1024;

/// `ProstCodec` with `CALL_BUFFER_BYTES` buffers (named in `build.rs`'s `codec_path`).
#[derive(Debug, Clone, Copy)]
pub struct SmallBufferCodec<T, U>(std::marker::PhantomData<(T, U)>);

impl<T, U> Default for SmallBufferCodec<T, U> {
    fn default() -> Self {
        Self(std::marker::PhantomData)
    }
}

fn settings() -> BufferSettings {
    BufferSettings::new(CALL_BUFFER_BYTES, YIELD_THRESHOLD_BYTES)
}

impl<T, U> Codec for SmallBufferCodec<T, U>
where
    T: prost::Message + Send + 'static,
    U: prost::Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = ProstDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstCodec::<T, U>::raw_encoder(settings())
    }

    fn decoder(&mut self) -> Self::Decoder {
        ProstCodec::<T, U>::raw_decoder(settings())
    }
}
