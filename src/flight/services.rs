//! The iceoryx2 services of the flight loop, opened the same way by navd, the replay
//! bench and camera processes: frames (`[u16]` pixels with a `FrameHeader` user header)
//! and their ready event, poses and their ready event, and the health heartbeat.
//! Service names and quotas come from `[services]` in config/navd.toml.

use super::messages::{FrameHeader, HealthMessage, MAX_FRAME_PIXELS, PoseMessage, pixels_crc32};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

/// An iceoryx2 error kept as the source of a `ServiceError`.
pub type Source = Box<dyn std::error::Error + Send + Sync>;

/// Errors of the services module; each names the service and says what failed, with
/// iceoryx2's own error as its source.
#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("'{name}' is not a valid iceoryx2 service name; fix [services] in the navd config")]
    Name {
        name: String,
        #[source]
        source: Source,
    },
    #[error("cannot create the iceoryx2 node '{name}'; is /dev/shm writable?")]
    Node {
        name: String,
        #[source]
        source: Source,
    },
    #[error(
        "cannot open or create service '{service}'; another process may have created it with other quotas (same [services] config on both sides)"
    )]
    Open {
        service: String,
        #[source]
        source: Source,
    },
    #[error("cannot create a port on service '{service}'")]
    Port {
        service: String,
        #[source]
        source: Source,
    },
    #[error("service '{service}': {op} failed")]
    Io {
        service: String,
        op: &'static str,
        #[source]
        source: Source,
    },
    #[error("frame of {got} pixels exceeds the frame service's {max}")]
    FrameTooLarge { got: usize, max: usize },
}

/// `e` and its sources, joined by ": " (for logs that print one line).
pub fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut s = e.source();
    while let Some(c) = s {
        out.push_str(": ");
        out.push_str(&c.to_string());
        s = c.source();
    }
    out
}

/// `[services]`: names and quotas.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    pub frames: String,
    pub frame_ready: String,
    pub poses: String,
    pub pose_ready: String,
    pub health: String,
    /// Frames a subscriber holds before the oldest is overwritten (navd drops the older
    /// ones it finds and counts them).
    pub frame_buffer: usize,
    /// Poses a subscriber holds.
    pub pose_buffer: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            frames: "bennunet/camera/frames".into(),
            frame_ready: "bennunet/camera/frame-ready".into(),
            poses: "bennunet/nav/poses".into(),
            pose_ready: "bennunet/nav/pose-ready".into(),
            health: "bennunet/nav/health".into(),
            frame_buffer: 2,
            pose_buffer: 64,
            max_publishers: 2,
            max_subscribers: 4,
            max_nodes: 8,
        }
    }
}

pub type FramePublisher = Publisher<ipc::Service, [u16], FrameHeader>;
pub type FrameSubscriber = Subscriber<ipc::Service, [u16], FrameHeader>;
pub type FrameSample = Sample<ipc::Service, [u16], FrameHeader>;
pub type PosePublisher = Publisher<ipc::Service, PoseMessage, ()>;
pub type PoseSubscriber = Subscriber<ipc::Service, PoseMessage, ()>;
pub type HealthPublisher = Publisher<ipc::Service, HealthMessage, ()>;
pub type HealthSubscriber = Subscriber<ipc::Service, HealthMessage, ()>;

fn name(n: &str) -> Result<ServiceName, ServiceError> {
    n.try_into().map_err(|e| ServiceError::Name { name: n.to_string(), source: Box::new(e) })
}

fn opened<T, E: std::error::Error + Send + Sync + 'static>(service: &str, r: Result<T, E>) -> Result<T, ServiceError> {
    r.map_err(|e| ServiceError::Open { service: service.to_string(), source: Box::new(e) })
}

/// The one way a port is made: the builder's result, its error named by the service.
fn port<T, E: std::error::Error + Send + Sync + 'static>(service: &str, r: Result<T, E>) -> Result<T, ServiceError> {
    r.map_err(|e| ServiceError::Port { service: service.to_string(), source: Box::new(e) })
}

fn io<T, E: std::error::Error + Send + Sync + 'static>(service: &str, op: &'static str, r: Result<T, E>) -> Result<T, ServiceError> {
    r.map_err(|e| ServiceError::Io { service: service.to_string(), op, source: Box::new(e) })
}

/// A node that turns SIGINT/SIGTERM into a stop request (`Node::wait` returns an error):
/// for the ground tools. navd owns its stop flag instead ([`flight_node`]).
pub fn node(node_name: &str) -> Result<Node<ipc::Service>, ServiceError> {
    make_node(node_name, SignalHandlingMode::HandleTerminationRequests)
}

/// navd's node: iceoryx2 installs no signal handler. Its signal capture keeps only the
/// last signal caught, so systemd's SIGTERM followed at once by SIGCONT (systemd.kill(5))
/// erased the stop request; navd's own flag (`navd::StopFlag`) listens to SIGTERM and
/// SIGINT alone.
pub fn flight_node(node_name: &str) -> Result<Node<ipc::Service>, ServiceError> {
    make_node(node_name, SignalHandlingMode::Disabled)
}

fn make_node(node_name: &str, mode: SignalHandlingMode) -> Result<Node<ipc::Service>, ServiceError> {
    // iceoryx2 warns on stdout that no config file was loaded; its defaults are ours.
    set_log_level(LogLevel::Error);
    let node_err = |source: Source| ServiceError::Node { name: node_name.to_string(), source };
    let n: NodeName = node_name.try_into().map_err(|e| node_err(Box::new(e)))?;
    NodeBuilder::new().name(&n).signal_handling_mode(mode).create::<ipc::Service>().map_err(|e| node_err(Box::new(e)))
}

fn frame_service(
    node: &Node<ipc::Service>,
    c: &ServiceConfig,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u16], FrameHeader>, ServiceError> {
    opened(
        &c.frames,
        node.service_builder(&name(&c.frames)?)
            .publish_subscribe::<[u16]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(c.frame_buffer.max(1))
            .history_size(0)
            .max_publishers(c.max_publishers)
            .max_subscribers(c.max_subscribers)
            .max_nodes(c.max_nodes)
            .open_or_create(),
    )
}

/// A service of fixed-size messages (poses, health).
fn message_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    service: &str,
    c: &ServiceConfig,
    buffer: usize,
    history: usize,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, ServiceError> {
    opened(
        service,
        node.service_builder(&name(service)?)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(buffer.max(1))
            .history_size(history)
            .max_publishers(c.max_publishers)
            .max_subscribers(c.max_subscribers)
            .max_nodes(c.max_nodes)
            .open_or_create(),
    )
}

/// Poses: no history (a late subscriber starts with the next frame).
fn pose_service(
    node: &Node<ipc::Service>,
    c: &ServiceConfig,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, PoseMessage, ()>, ServiceError> {
    message_service(node, &c.poses, c, c.pose_buffer, 0)
}

/// Health: the last heartbeat is kept for a subscriber that joins later.
fn health_service(
    node: &Node<ipc::Service>,
    c: &ServiceConfig,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, HealthMessage, ()>, ServiceError> {
    message_service(node, &c.health, c, 4, 1)
}

fn event(
    node: &Node<ipc::Service>,
    service: &str,
    c: &ServiceConfig,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, ServiceError> {
    opened(service, node.service_builder(&name(service)?).event().max_nodes(c.max_nodes).open_or_create())
}

/// The camera side: publishes frames and wakes navd.
pub struct CameraPort {
    publisher: FramePublisher,
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl CameraPort {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<CameraPort, ServiceError> {
        let publisher = port(&c.frames, frame_service(node, c)?.publisher_builder().initial_max_slice_len(MAX_FRAME_PIXELS).create())?;
        let notifier = port(&c.frame_ready, event(node, &c.frame_ready, c)?.notifier_builder().create())?;
        Ok(CameraPort { publisher, notifier, service: c.frames.clone() })
    }

    /// Sends a frame: the header as given except `crc32`, which is computed here.
    pub fn send(&self, mut header: FrameHeader, pixels: &[u16]) -> Result<(), ServiceError> {
        header.crc32 = pixels_crc32(pixels);
        self.send_raw(header, pixels)
    }

    /// Sends a frame with the header exactly as given (tests use it for bad CRCs).
    pub fn send_raw(&self, header: FrameHeader, pixels: &[u16]) -> Result<(), ServiceError> {
        if pixels.len() > MAX_FRAME_PIXELS {
            return Err(ServiceError::FrameTooLarge { got: pixels.len(), max: MAX_FRAME_PIXELS });
        }
        let mut s = io(&self.service, "loan", self.publisher.loan_slice_uninit(pixels.len()))?;
        *s.user_header_mut() = header;
        let s = s.write_from_slice(pixels);
        io(&self.service, "send", s.send())?;
        io(&self.service, "notify", self.notifier.notify())?;
        Ok(())
    }
}

/// navd's side of the frames.
pub struct FramePort {
    subscriber: FrameSubscriber,
    listener: Listener<ipc::Service>,
    service: String,
}

/// The shortest timed wait on an event listener. iceoryx2's listener waits on a unix
/// datagram socket with SO_RCVTIMEO set to the timeout, and a timeout that rounds to zero
/// microseconds means *no* timeout to the kernel: the wait would block until the next
/// event, which may never come (a replay once hung so at the end of its sending window,
/// under qemu-system). [`wait_event`] returns at once for shorter waits.
pub const SHORTEST_WAIT: Duration = Duration::from_millis(1);

/// Blocks until an event on `listener` or the timeout (no busy spin); a signal ends the
/// wait early (the caller then sees the stop request). A timeout under [`SHORTEST_WAIT`]
/// returns at once: a caller that must not spin asks for at least that.
fn wait_event(listener: &Listener<ipc::Service>, timeout: Duration, service: &str) -> Result<(), ServiceError> {
    if timeout < SHORTEST_WAIT {
        return Ok(());
    }
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ServiceError::Io { service: service.to_string(), op: "wait", source: Box::new(e) }),
    }
}

impl FramePort {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<FramePort, ServiceError> {
        let subscriber = port(&c.frames, frame_service(node, c)?.subscriber_builder().buffer_size(c.frame_buffer.max(1)).create())?;
        let listener = port(&c.frame_ready, event(node, &c.frame_ready, c)?.listener_builder().create())?;
        Ok(FramePort { subscriber, listener, service: c.frames.clone() })
    }

    /// Blocks until a frame-ready event or the timeout ([`wait_event`]).
    pub fn wait(&self, timeout: Duration) -> Result<(), ServiceError> {
        wait_event(&self.listener, timeout, &self.service)
    }

    pub fn receive(&self) -> Result<Option<FrameSample>, ServiceError> {
        io(&self.service, "receive", self.subscriber.receive())
    }
}

/// navd's side of the poses and the heartbeat.
pub struct PosePort {
    publisher: PosePublisher,
    notifier: Notifier<ipc::Service>,
    health: HealthPublisher,
    service: String,
}

impl PosePort {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<PosePort, ServiceError> {
        let publisher = port(&c.poses, pose_service(node, c)?.publisher_builder().create())?;
        let notifier = port(&c.pose_ready, event(node, &c.pose_ready, c)?.notifier_builder().create())?;
        let health = port(&c.health, health_service(node, c)?.publisher_builder().create())?;
        Ok(PosePort { publisher, notifier, health, service: c.poses.clone() })
    }

    pub fn publish(&self, pose: PoseMessage) -> Result<(), ServiceError> {
        let s = io(&self.service, "loan", self.publisher.loan_uninit())?;
        io(&self.service, "send", s.write_payload(pose).send())?;
        io(&self.service, "notify", self.notifier.notify())?;
        Ok(())
    }

    pub fn heartbeat(&self, h: HealthMessage) -> Result<(), ServiceError> {
        let s = io(&self.service, "health loan", self.health.loan_uninit())?;
        io(&self.service, "health send", s.write_payload(h).send())?;
        Ok(())
    }
}

/// A consumer of poses (the replay bench, ground monitors).
pub struct PoseSink {
    subscriber: PoseSubscriber,
    listener: Listener<ipc::Service>,
    health: HealthSubscriber,
    service: String,
}

impl PoseSink {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<PoseSink, ServiceError> {
        let subscriber = port(&c.poses, pose_service(node, c)?.subscriber_builder().create())?;
        let listener = port(&c.pose_ready, event(node, &c.pose_ready, c)?.listener_builder().create())?;
        let health = port(&c.health, health_service(node, c)?.subscriber_builder().create())?;
        Ok(PoseSink { subscriber, listener, health, service: c.poses.clone() })
    }

    /// Waits up to `timeout` for a pose event, then returns the next pose if any.
    pub fn next(&self, timeout: Duration) -> Result<Option<PoseMessage>, ServiceError> {
        if let Some(p) = io(&self.service, "receive", self.subscriber.receive())? {
            return Ok(Some(*p));
        }
        wait_event(&self.listener, timeout, &self.service)?;
        Ok(io(&self.service, "receive", self.subscriber.receive())?.map(|p| *p))
    }

    /// Drops every pose waiting (a replay's start: nothing from an earlier run counts).
    pub fn drain(&self) {
        while let Ok(Some(_)) = self.subscriber.receive() {}
    }

    /// The latest heartbeat, if one arrived.
    pub fn latest_health(&self) -> Option<HealthMessage> {
        let mut last = None;
        while let Ok(Some(h)) = self.health.receive() {
            last = Some(*h);
        }
        last
    }
}
