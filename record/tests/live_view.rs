//! `LiveView` over Zenoh on 127.0.0.1: a WebSocket client speaking Foxglove's protocol (`foxglove.sdk.v1`)
//! sees every data key advertised with its ROS 2 schema, subscribes to `z_t` and decodes what arrives with
//! nothing but the advertised schema text.

mod common;

use std::time::{Duration, Instant};

use common::*;
use falcon_common::config::ZenohMode;
use falcon_common::msg::Latent;
use falcon_common::transport::Node;
use falcon_common::{Clock, FalconConfig, Role};
use falcon_record::{ros_topic, LiveView, Ros2Schema};
use serde_json::{json, Value};
use tungstenite::client::IntoClientRequest;
use tungstenite::Message;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn a_foxglove_client_sees_every_channel_and_decodes_z_t_from_its_schema() {
    let robot = format!("view-test-{}", std::process::id());
    let port = free_port();
    let mut router_config = FalconConfig { robot: robot.clone(), ..FalconConfig::default() };
    router_config.zenoh.mode = ZenohMode::Router;
    router_config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    let router = Node::open(&router_config, Role::Tool, Clock::Wall).expect("opening the test router");
    let mut view_config = FalconConfig { robot, ..FalconConfig::default() };
    view_config.zenoh.mode = ZenohMode::Client;
    view_config.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")];
    let view_node = Node::open(&view_config, Role::Tool, Clock::Wall).expect("opening the view's node");
    let view = LiveView::start(&view_node, "127.0.0.1", 0).unwrap();
    let keys = router.keys().clone();
    assert_eq!(view.channels(), keys.data_keys().len());

    let mut request = format!("ws://127.0.0.1:{}", view.port()).into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(request).expect("the WebSocket handshake");
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    let read = |ws: &mut tungstenite::WebSocket<_>| -> Option<Message> {
        assert!(Instant::now() < deadline, "no answer from the live view in 20 s");
        match ws.read() {
            Ok(m) => Some(m),
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::WouldBlock => None,
            Err(tungstenite::Error::Io(e)) if e.kind() == std::io::ErrorKind::TimedOut => None,
            Err(e) => panic!("reading from the live view: {e}"),
        }
    };

    // serverInfo, then the advertisement of every channel.
    let mut channels: Vec<Value> = Vec::new();
    while channels.len() < view.channels() {
        if let Some(Message::Text(text)) = read(&mut ws) {
            let msg: Value = serde_json::from_str(&text).unwrap();
            if msg["op"] == "advertise" {
                channels.extend(msg["channels"].as_array().unwrap().iter().cloned());
            }
        }
    }
    for channel in &channels {
        assert_eq!(channel["encoding"], "cdr", "{channel}");
        assert_eq!(channel["schemaEncoding"], "ros2msg", "{channel}");
        let name = channel["schemaName"].as_str().unwrap();
        Ros2Schema::parse(name, channel["schema"].as_str().unwrap()).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    let topic = ros_topic(&keys.latent());
    let z_channel = channels.iter().find(|c| c["topic"] == topic.as_str()).expect("z_t is advertised");
    assert_eq!(z_channel["schemaName"], "falcon_msgs/msg/Latent");
    let schema = Ros2Schema::parse("falcon_msgs/msg/Latent", z_channel["schema"].as_str().unwrap()).unwrap();
    let subscribe = json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": z_channel["id"]}]});
    ws.send(Message::Text(subscribe.to_string().into())).unwrap();

    // Publish z_t until one arrives: opcode 1, subscription id, log time, then the CDR payload.
    let publisher = router.publisher::<Latent>(keys.latent()).unwrap();
    let mut z = latent(3);
    z.progress = 0.625;
    let decoded = loop {
        publisher.put(&z).unwrap();
        if let Some(Message::Binary(data)) = read(&mut ws) {
            assert_eq!(data[0], 0x01, "a message-data frame");
            assert_eq!(u32::from_le_bytes(data[1..5].try_into().unwrap()), 7, "our subscription");
            break schema.decode(&data[13..]).unwrap();
        }
    };
    assert_eq!(decoded["progress"], 0.625);
    assert_eq!(decoded["task_id"], z.task_id.as_str());
    assert_eq!(decoded["h"].as_array().unwrap().len(), z.h.len());
    assert!(view.counters().forwarded.load(std::sync::atomic::Ordering::Relaxed) > 0);
    let _ = ws.close(None);
}
