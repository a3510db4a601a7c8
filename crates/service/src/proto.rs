//! Generated gRPC code for `mirrorview.v1` (server and client) and its file descriptor set.
#![allow(missing_docs, clippy::all, clippy::pedantic)] // generated code

tonic::include_proto!("mirrorview.v1");

/// The encoded `FileDescriptorSet` of the proto files, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/mirrorview_descriptor.bin"));
