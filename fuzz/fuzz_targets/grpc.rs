//! gRPC request handling: arbitrary bytes decoded as each request message (prost; whatever
//! decodes is a request a client could send) and sent to a real service on loopback (the paper's
//! views from a still frame). Every call must come back — OK or a status — and the service must
//! keep serving (checked every call with GetStatus).
#![no_main]

use std::sync::OnceLock;
use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self};
use prost::Message;

struct Env {
    rt: tokio::runtime::Runtime,
    client: MirrorviewClient<tonic::transport::Channel>,
}

fn env() -> &'static Env {
    static ENV: OnceLock<Env> = OnceLock::new();
    ENV.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
        let dir = std::env::temp_dir().join(format!("mirrorview-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A still camera frame (mid gray PNG, 640×480).
        let png = dir.join("cam.png");
        let rgb = vec![128u8; 640 * 480 * 3];
        image::save_buffer(&png, &rgb, 640, 480, image::ExtendedColorType::Rgb8).unwrap();
        let optics = include_str!("../../deploy/paper-table1.toml");
        let cfg_path = dir.join("serve.toml");
        std::fs::write(&cfg_path, format!("{optics}\n[service]\nsource = \"still:{}@30\"\nmax_requests_per_s = 10000\n", png.display())).unwrap();
        let cfg = mirrorview_service::ServiceConfig::load(&cfg_path).unwrap();
        let client = rt.block_on(async {
            let svc = mirrorview_service::Service::new(&cfg).unwrap();
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            let addr = format!("http://{}", listener.local_addr().unwrap());
            tokio::spawn(svc.serve(listener, std::future::pending::<()>()));
            MirrorviewClient::connect(addr).await.unwrap().max_decoding_message_size(32 << 20)
        });
        Env { rt, client }
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else { return };
    let e = env();
    let mut c = e.client.clone();
    e.rt.block_on(async move {
        let t = Duration::from_secs(10);
        match which % 5 {
            0 => {
                if let Ok(r) = proto::StreamFramesRequest::decode(body) {
                    if let Ok(Ok(resp)) = tokio::time::timeout(t, c.stream_frames(r)).await {
                        let mut st = resp.into_inner();
                        let _ = tokio::time::timeout(t, st.message()).await.expect("a frame or an error in time");
                    }
                }
            }
            1 => {
                if let Ok(r) = proto::SnapshotRequest::decode(body) {
                    let _ = tokio::time::timeout(t, c.get_snapshot(r)).await.expect("answered in time");
                }
            }
            2 => {
                if let Ok(r) = proto::SetViewOverrideRequest::decode(body) {
                    let _ = tokio::time::timeout(t, c.set_view_override(r)).await.expect("answered in time");
                }
            }
            3 => {
                let _ = tokio::time::timeout(t, c.list_views(proto::ListViewsRequest {})).await.expect("answered");
            }
            _ => {
                if let Ok(r) = proto::StreamVehicleStateRequest::decode(body) {
                    if let Ok(Ok(resp)) = tokio::time::timeout(t, c.stream_vehicle_state(r)).await {
                        let _ = tokio::time::timeout(t, resp.into_inner().message()).await.expect("a state in time");
                    }
                }
            }
        }
        c.get_status(proto::GetStatusRequest {}).await.expect("the service keeps serving");
    });
});
