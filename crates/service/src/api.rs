//! The `Mirrorview` RPCs: each request admitted by the rate limit, frame streams following
//! their key's channel latest-frame-wins (a slow client skips frames, counted as missed), the
//! vehicle state, overrides and the status.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use mirrorview_can::Override;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

use crate::error::{Error, Result};
use crate::follow::{self, wake, Item, Wake};
use crate::hub::Hub;
use crate::limits::{Limits, RateLimiter};
use crate::proto;
use crate::proto::mirrorview_server::Mirrorview;
use crate::selection::{instant_in, unix_ns_in};
use crate::streams::Key;

/// The RPC handlers' state.
pub(crate) struct Api {
    hub: Arc<Hub>,
    limits: Limits,
    rates: Arc<RateLimiter>,
    /// `[service] allow_remote_override`.
    allow_remote_override: bool,
}

type FrameStream = Pin<Box<dyn Stream<Item = Result<proto::Frame, Status>> + Send>>;
type StateStream = Pin<Box<dyn Stream<Item = Result<proto::VehicleState, Status>> + Send>>;
type BlindSpotStream = Pin<Box<dyn Stream<Item = Result<proto::BlindSpotStatus, Status>> + Send>>;

impl Api {
    /// The RPCs over `hub`; `rates` is shared with the web display (one budget per address).
    pub fn new(hub: Arc<Hub>, limits: Limits, rates: Arc<RateLimiter>, allow_remote_override: bool) -> Self {
        Api { hub, limits, rates, allow_remote_override }
    }

    /// PERMISSION_DENIED unless the caller may change state (`what`): a loopback client, one that
    /// presented a client certificate (`[service.tls] client_ca` verified it in the handshake),
    /// or anyone with `service.allow_remote_override`.
    fn authorize<T>(&self, req: &Request<T>, what: &str) -> Result<(), Status> {
        let has_cert = req.peer_certs().is_some_and(|c| !c.is_empty());
        if may_change_state(self.allow_remote_override, req.remote_addr(), has_cert) {
            return Ok(());
        }
        let from = req.remote_addr().map_or_else(|| "an unknown address".into(), |a| a.to_string());
        Err(Status::permission_denied(format!(
            "{what} from {from}: state-changing calls need a loopback client or a client certificate from service.tls.client_ca (service.allow_remote_override = true opens them to any client)"
        )))
    }

    /// RESOURCE_EXHAUSTED when this client address made more than `max_requests_per_s` requests
    /// in the last second.
    fn admit<T>(&self, req: &Request<T>) -> Result<(), Status> {
        let Some(ip) = req.remote_addr().map(|a| a.ip()) else { return Ok(()) };
        self.rates.admit(ip).map_err(Status::resource_exhausted)
    }

    /// `NOT_FOUND` unless `view` is a configured view (`auto` included when `auto_ok`).
    fn check_view(&self, view: &str, auto_ok: bool) -> Result<()> {
        if (auto_ok && view == "auto") || self.hub.catalog().map(view).is_some() {
            return Ok(());
        }
        Err(Error::UnknownView { name: view.into(), known: self.hub.catalog().names() })
    }

    fn key(&self, view: &str, encoding: i32, jpeg_quality: u32) -> Result<Key> {
        self.check_view(view, true)?;
        let encoding = match proto::Encoding::try_from(encoding) {
            Ok(proto::Encoding::Unspecified) => proto::Encoding::Jpeg,
            Ok(e) => e,
            Err(_) => {
                return Err(Error::BadArgument {
                    field: "encoding",
                    value: encoding.to_string(),
                    allowed: "ENCODING_JPEG (1), ENCODING_RGB8 (2) or ENCODING_H264 (3)".into(),
                })
            }
        };
        if encoding == proto::Encoding::H264 {
            if let Some(why) = self.hub.catalog().h264_refusal(view) {
                return Err(Error::BadArgument {
                    field: "encoding",
                    value: "ENCODING_H264".into(),
                    allowed: format!("ENCODING_JPEG or ENCODING_RGB8 here: {why}"),
                });
            }
            if jpeg_quality != 0 {
                return Err(Error::BadArgument {
                    field: "jpeg_quality",
                    value: jpeg_quality.to_string(),
                    allowed: "0 with ENCODING_H264 (its rate is the server's [service.h264] bitrate_kbps)"
                        .into(),
                });
            }
            return Ok(Key {
                view: view.into(),
                encoding,
                quality: self.hub.catalog().h264().config.bitrate_kbps,
            });
        }
        if jpeg_quality > 100 {
            return Err(Error::BadArgument {
                field: "jpeg_quality",
                value: jpeg_quality.to_string(),
                allowed: "in [1, 100], or 0 for the server's default".into(),
            });
        }
        let quality = match encoding {
            proto::Encoding::Rgb8 => 0,
            _ if jpeg_quality == 0 => self.hub.catalog().default_quality(),
            _ => jpeg_quality,
        };
        Ok(Key { view: view.into(), encoding, quality })
    }
}

/// Whether a caller may change state: anyone with `allow_remote`, else a loopback address or a
/// verified client certificate. An unknown address (no TCP peer) is not loopback.
fn may_change_state(allow_remote: bool, remote: Option<std::net::SocketAddr>, has_cert: bool) -> bool {
    allow_remote || has_cert || remote.is_some_and(|a| a.ip().is_loopback())
}

#[tonic::async_trait]
impl Mirrorview for Api {
    async fn list_views(
        &self,
        req_: Request<proto::ListViewsRequest>,
    ) -> Result<Response<proto::ListViewsResponse>, Status> {
        self.admit(&req_)?;
        let views = self.hub.catalog().view_info().to_vec();
        let default_view = self.hub.vehicle().views().default.clone();
        Ok(Response::new(proto::ListViewsResponse { views, default_view }))
    }

    type StreamFramesStream = FrameStream;

    async fn stream_frames(
        &self,
        req: Request<proto::StreamFramesRequest>,
    ) -> Result<Response<FrameStream>, Status> {
        self.admit(&req)?;
        let peer = req.remote_addr().map_or_else(|| "?".into(), |a| a.to_string());
        let r = req.into_inner();
        let key = self.key(&r.view, r.encoding, r.jpeg_quality)?;
        let hub = self.hub.clone();
        let limits = self.limits;
        let Some(id) = hub.clients().admit(limits.max_clients, &peer, &r.view) else {
            return Err(Status::resource_exhausted(format!(
                "service.max_clients = {} frame streams are open; close one or raise the limit",
                limits.max_clients
            )));
        };
        tracing::info!(
            "client {id} ({peer}) opened a stream of {} ({:?}{})",
            r.view,
            key.encoding,
            if key.quality > 0 { format!(", quality {}", key.quality) } else { String::new() }
        );
        let (tx, out) = mpsc::channel(1);
        let max_bytes = limits.max_message_bytes;
        follow::spawn(hub, key, id, limits, tx, move |f| {
            // 64 bytes cover the other fields' encoding.
            if f.data.len() + 64 > max_bytes {
                return Item::Last(Err(Status::resource_exhausted(format!(
                    "a {} frame of {} bytes exceeds service.max_message_bytes = {max_bytes}; ask for JPEG or raise the limit",
                    f.view,
                    f.data.len(),
                ))));
            }
            Item::Send(Ok(f))
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }

    async fn get_snapshot(
        &self,
        req: Request<proto::SnapshotRequest>,
    ) -> Result<Response<proto::Frame>, Status> {
        self.admit(&req)?;
        let r = req.into_inner();
        if r.encoding == proto::Encoding::H264 as i32 {
            return Err(Error::BadArgument {
                field: "encoding",
                value: "ENCODING_H264".into(),
                allowed: "ENCODING_JPEG or ENCODING_RGB8 for a snapshot (one H.264 frame decodes only with those before it; stream it with StreamFrames)".into(),
            }
            .into());
        }
        let key = self.key(&r.view, r.encoding, r.jpeg_quality)?;
        // Dropped on every way out, the client's deadline cancelling this future included.
        let mut sub = self.hub.streams().subscribe(&key);
        let rx = sub.rx();
        let wait = async {
            loop {
                if let Some(p) = rx.borrow_and_update().clone() {
                    return Some(p.frame.clone());
                }
                if rx.changed().await.is_err() {
                    return None;
                }
            }
        };
        let got = tokio::time::timeout(Duration::from_secs(5), wait).await;
        drop(sub);
        match got {
            Ok(Some(f)) => Ok(Response::new(f)),
            _ => {
                Err(Status::unavailable("no frame within 5 s: the source is not delivering (see GetStatus)"))
            }
        }
    }

    type StreamVehicleStateStream = StateStream;

    async fn stream_vehicle_state(
        &self,
        req_: Request<proto::StreamVehicleStateRequest>,
    ) -> Result<Response<StateStream>, Status> {
        self.admit(&req_)?;
        Ok(Response::new(follow_watch(&self.hub, self.hub.vehicle().watch())))
    }

    async fn set_view_override(
        &self,
        req: Request<proto::SetViewOverrideRequest>,
    ) -> Result<Response<proto::SetViewOverrideResponse>, Status> {
        self.admit(&req)?;
        self.authorize(&req, "SetViewOverride")?;
        let r = req.into_inner();
        if r.view.is_empty() {
            let (active, _) = self.hub.vehicle().set_override(None);
            return Ok(Response::new(proto::SetViewOverrideResponse {
                active_view: active,
                expires_unix_ns: 0,
            }));
        }
        self.check_view(&r.view, false)?;
        if r.duration_ms > 3_600_000 {
            return Err(Error::BadArgument {
                field: "duration_ms",
                value: r.duration_ms.to_string(),
                allowed: "in [1, 3600000], or 0 for the server's default".into(),
            }
            .into());
        }
        let d = if r.duration_ms == 0 {
            self.hub.vehicle().default_override()
        } else {
            Duration::from_millis(u64::from(r.duration_ms))
        };
        let o = Override { view: r.view.clone(), until: instant_in(d), until_unix_ns: unix_ns_in(d) };
        let expires = o.until_unix_ns;
        let (active, _) = self.hub.vehicle().set_override(Some(o));
        Ok(Response::new(proto::SetViewOverrideResponse { active_view: active, expires_unix_ns: expires }))
    }

    type StreamBlindSpotStream = BlindSpotStream;

    async fn stream_blind_spot(
        &self,
        req_: Request<proto::StreamBlindSpotRequest>,
    ) -> Result<Response<BlindSpotStream>, Status> {
        self.admit(&req_)?;
        Ok(Response::new(follow_watch(&self.hub, self.hub.monitor().watch())))
    }

    async fn get_status(
        &self,
        req_: Request<proto::GetStatusRequest>,
    ) -> Result<Response<proto::Status>, Status> {
        self.admit(&req_)?;
        Ok(Response::new(crate::report::status(&self.hub)))
    }
}

/// A stream of a `watch` channel's values: the current one at once, then each change
/// (latest-wins: a slow client skips values, never the newest), until the client goes or the
/// service shuts down. The task is tracked by the hub.
fn follow_watch<T: Clone + Send + Sync + 'static>(
    hub: &Hub,
    mut rx: tokio::sync::watch::Receiver<T>,
) -> Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>> {
    let mut shutdown = hub.on_shutdown();
    let (tx, out) = mpsc::channel(4);
    hub.tasks().spawn(async move {
        loop {
            let state = rx.borrow_and_update().clone();
            if *shutdown.borrow() || tx.send(Ok(state)).await.is_err() {
                break;
            }
            if !matches!(wake(&mut rx, &mut shutdown, &tx).await, Wake::Changed) {
                break;
            }
        }
    });
    Box::pin(ReceiverStream::new(out))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::may_change_state;

    #[test]
    fn only_loopback_or_a_client_certificate_changes_state_unless_opened() {
        let at = |s: &str| Some(s.parse().unwrap());
        assert!(may_change_state(false, at("127.0.0.1:5000"), false));
        assert!(may_change_state(false, at("127.8.9.10:5000"), false));
        assert!(may_change_state(false, at("[::1]:5000"), false));
        assert!(
            !may_change_state(false, at("192.0.2.7:5000"), false),
            "a remote client without a certificate"
        );
        assert!(!may_change_state(false, at("[2001:db8::1]:5000"), false));
        assert!(!may_change_state(false, None, false), "no peer address: not loopback");
        assert!(may_change_state(false, at("192.0.2.7:5000"), true), "a verified client certificate");
        assert!(may_change_state(true, at("192.0.2.7:5000"), false), "service.allow_remote_override");
    }
}
