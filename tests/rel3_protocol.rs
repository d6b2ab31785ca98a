//! Issue 21 item 8 (WebSocket manners): a close from the client is echoed with its code.

#![allow(clippy::unwrap_used)]

mod api_server;
mod config_toml;

use std::time::Duration;

use api_server::ApiServer;
use config_toml::ConfigToml;
use dispwatch::api::ApiState;
use dispwatch::config::Config;
use dispwatch::pipeline;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::Message;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_close_is_echoed() {
    let toml = ConfigToml::synthetic(320, 240)
        .realtime(30.0)
        .target("span-1", [40, 60, 48, 48]);
    let cfg = Config::parse(&toml.text(), "test").unwrap();
    let handle = pipeline::start(&cfg).unwrap();
    let state = ApiState::new(handle.clone(), &cfg.server, None);
    let api = ApiServer::start(state).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/api/v1/stream", api.addr))
        .await
        .unwrap();
    // The hello first, then the client says goodbye.
    let hello = tokio::time::timeout(Duration::from_secs(10), ws.next())
        .await
        .unwrap();
    assert!(matches!(hello, Some(Ok(Message::Text(_)))), "{hello:?}");
    ws.send(Message::Close(Some(CloseFrame {
        code: CloseCode::Normal,
        reason: "bye".into(),
    })))
    .await
    .unwrap();
    let mut echoed = None;
    while let Ok(Some(m)) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
        match m {
            Ok(Message::Close(f)) => {
                echoed = Some(f.map(|f| f.code));
                break;
            }
            Ok(_) => continue,
            Err(e) => panic!("the server dropped the connection instead of echoing the close: {e}"),
        }
    }
    assert_eq!(
        echoed,
        Some(Some(CloseCode::Normal)),
        "no close frame came back"
    );
    api.stop(Duration::from_secs(5)).await;
    handle.shutdown(Duration::from_secs(5)).await;
}
