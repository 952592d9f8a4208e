//! `dmcm view` as Foxglove meets it: a WebSocket client speaking `foxglove.websocket.v1`
//! gets the server's info, an advertised JSON channel with its JSON Schema for a run's
//! metrics, and, once subscribed, the metrics as they are published, decodable as JSON.

mod support;
use dmcm_common::bus::{Bus, Qos};
use dmcm_common::codec;
use dmcm_common::schema::Metrics;
use futures::{SinkExt, StreamExt};
use std::time::Duration;
use support::*;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

async fn next_text(
    ws: &mut (impl StreamExt<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin),
) -> serde_json::Value {
    loop {
        match tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .expect("a message within 20 s")
            .unwrap()
            .unwrap()
        {
            Message::Text(t) => return serde_json::from_str(&t).unwrap(),
            _ => continue,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foxglove_client_sees_a_runs_metrics_live_as_json() {
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _router = Proc::spawn(dmcm().args(["router", "--listen", &endpoint]));
    wait_for_port(port, Duration::from_secs(20));
    let ws_port = free_port();
    let _view = Proc::spawn(dmcm().args(["view", "--run", "v", "--serve", &format!("127.0.0.1:{ws_port}")]).args([
        "--mode",
        "client",
        "--connect",
        &endpoint,
    ]));
    let bus = zenoh_client(&endpoint).await;
    wait_alive(&bus, "dmcm/v/alive/view/view").await;
    wait_for_port(ws_port, Duration::from_secs(20));

    let mut request = format!("ws://127.0.0.1:{ws_port}").into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse().unwrap());
    let (mut ws, response) = tokio_tungstenite::connect_async(request).await.unwrap();
    assert_eq!(response.headers()["Sec-WebSocket-Protocol"], "foxglove.websocket.v1");
    assert_eq!(next_text(&mut ws).await["op"], "serverInfo");

    let metrics = bus.publisher("dmcm/v/metrics/meta_learner/learner/metrics/v1", Qos::CONTROL).await.unwrap();
    let put = |step: u64| {
        let m = Metrics { step, values: [("meta_loss".to_string(), 1.0 / step as f64)].into_iter().collect() };
        codec::encode(&m, "learner", step - 1, 0).unwrap()
    };
    metrics.put(put(1)).await.unwrap();
    let advertised = next_text(&mut ws).await;
    assert_eq!(advertised["op"], "advertise");
    let channel = &advertised["channels"][0];
    assert_eq!(channel["topic"], "dmcm/v/metrics/meta_learner/learner/metrics/v1/json");
    assert_eq!((channel["encoding"].as_str(), channel["schemaEncoding"].as_str()), (Some("json"), Some("jsonschema")));
    let schema: serde_json::Value = serde_json::from_str(channel["schema"].as_str().unwrap()).unwrap();
    assert_eq!(schema["title"], "dmcm.Metrics");

    let subscribe =
        serde_json::json!({ "op": "subscribe", "subscriptions": [{ "id": 7, "channelId": channel["id"] }] });
    ws.send(Message::text(subscribe.to_string())).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    for step in 2..=4 {
        metrics.put(put(step)).await.unwrap();
    }
    // Step 1 was put before the subscription: the bridge may still be forwarding it when
    // the subscription lands, so it may or may not arrive; 2..=4 must, in order.
    let mut steps = Vec::new();
    while steps.last() != Some(&4) {
        let frame = match tokio::time::timeout(Duration::from_secs(20), ws.next()).await.unwrap().unwrap().unwrap() {
            Message::Binary(b) => b,
            _ => continue,
        };
        assert_eq!(frame[0], 1, "opcode: message data");
        assert_eq!(u32::from_le_bytes(frame[1..5].try_into().unwrap()), 7, "our subscription id");
        let value: serde_json::Value = serde_json::from_slice(&frame[13..]).unwrap();
        let step = value["step"].as_u64().unwrap();
        assert_eq!(value["values"]["meta_loss"].as_f64(), Some(1.0 / step as f64));
        steps.push(step);
    }
    let after: Vec<u64> = steps.iter().copied().filter(|&s| s > 1).collect();
    assert_eq!(after, vec![2, 3, 4], "every metrics message after the subscription, in order: {steps:?}");
    assert!(steps.len() <= 4 && steps.iter().filter(|&&s| s == 1).count() <= 1, "no message twice: {steps:?}");
    bus.close().await.unwrap();
}
