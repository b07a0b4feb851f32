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

/// Errors of the services module; each names the service and says what failed.
#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("'{name}' is not a valid iceoryx2 service name ({message}); fix [services] in the navd config")]
    Name { name: String, message: String },
    #[error("cannot create the iceoryx2 node: {0}; is /dev/shm writable?")]
    Node(String),
    #[error(
        "cannot open or create service '{service}': {message}; another process may have created it with other quotas (same [services] config on both sides)"
    )]
    Open { service: String, message: String },
    #[error("cannot create a port on service '{service}': {message}")]
    Port { service: String, message: String },
    #[error("service '{service}': {message}")]
    Io { service: String, message: String },
    #[error("frame of {got} pixels exceeds the frame service's {max}")]
    FrameTooLarge { got: usize, max: usize },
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
    n.try_into().map_err(|e| ServiceError::Name { name: n.to_string(), message: format!("{e:?}") })
}

fn open_err(service: &str) -> impl Fn(String) -> ServiceError + '_ {
    move |message| ServiceError::Open { service: service.to_string(), message }
}

fn port_err(service: &str) -> impl Fn(String) -> ServiceError + '_ {
    move |message| ServiceError::Port { service: service.to_string(), message }
}

/// A node that turns SIGINT/SIGTERM into a stop request (`Node::wait` returns an error).
pub fn node(node_name: &str) -> Result<Node<ipc::Service>, ServiceError> {
    // iceoryx2 warns on stdout that no config file was loaded; its defaults are ours.
    set_log_level(LogLevel::Error);
    let n: NodeName = node_name.try_into().map_err(|e| ServiceError::Node(format!("node name '{node_name}': {e:?}")))?;
    NodeBuilder::new()
        .name(&n)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| ServiceError::Node(format!("{e:?}")))
}

fn frame_service(
    node: &Node<ipc::Service>,
    c: &ServiceConfig,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u16], FrameHeader>, ServiceError> {
    node.service_builder(&name(&c.frames)?)
        .publish_subscribe::<[u16]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(c.frame_buffer.max(1))
        .history_size(0)
        .max_publishers(c.max_publishers)
        .max_subscribers(c.max_subscribers)
        .max_nodes(c.max_nodes)
        .open_or_create()
        .map_err(|e| open_err(&c.frames)(format!("{e:?}")))
}

/// A service of fixed-size messages (poses, health).
fn message_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    service: &str,
    c: &ServiceConfig,
    buffer: usize,
    history: usize,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, ServiceError> {
    node.service_builder(&name(service)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(buffer.max(1))
        .history_size(history)
        .max_publishers(c.max_publishers)
        .max_subscribers(c.max_subscribers)
        .max_nodes(c.max_nodes)
        .open_or_create()
        .map_err(|e| open_err(service)(format!("{e:?}")))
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
    node.service_builder(&name(service)?).event().max_nodes(c.max_nodes).open_or_create().map_err(|e| open_err(service)(format!("{e:?}")))
}

/// The camera side: publishes frames and wakes navd.
pub struct CameraPort {
    publisher: FramePublisher,
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl CameraPort {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<CameraPort, ServiceError> {
        let publisher = frame_service(node, c)?
            .publisher_builder()
            .initial_max_slice_len(MAX_FRAME_PIXELS)
            .create()
            .map_err(|e| port_err(&c.frames)(format!("{e:?}")))?;
        let notifier = event(node, &c.frame_ready, c)?.notifier_builder().create().map_err(|e| port_err(&c.frame_ready)(format!("{e:?}")))?;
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
        let io = |m: String| ServiceError::Io { service: self.service.clone(), message: m };
        let mut s = self.publisher.loan_slice_uninit(pixels.len()).map_err(|e| io(format!("loan: {e:?}")))?;
        *s.user_header_mut() = header;
        let s = s.write_from_slice(pixels);
        s.send().map_err(|e| io(format!("send: {e:?}")))?;
        self.notifier.notify().map_err(|e| io(format!("notify: {e:?}")))?;
        Ok(())
    }
}

/// navd's side of the frames.
pub struct FramePort {
    pub subscriber: FrameSubscriber,
    pub listener: Listener<ipc::Service>,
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
        Err(e) => Err(ServiceError::Io { service: service.to_string(), message: format!("wait: {e:?}") }),
    }
}

impl FramePort {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<FramePort, ServiceError> {
        let subscriber = frame_service(node, c)?
            .subscriber_builder()
            .buffer_size(c.frame_buffer.max(1))
            .create()
            .map_err(|e| port_err(&c.frames)(format!("{e:?}")))?;
        let listener = event(node, &c.frame_ready, c)?.listener_builder().create().map_err(|e| port_err(&c.frame_ready)(format!("{e:?}")))?;
        Ok(FramePort { subscriber, listener, service: c.frames.clone() })
    }

    /// Blocks until a frame-ready event or the timeout ([`wait_event`]).
    pub fn wait(&self, timeout: Duration) -> Result<(), ServiceError> {
        wait_event(&self.listener, timeout, &self.service)
    }

    pub fn receive(&self) -> Result<Option<FrameSample>, ServiceError> {
        self.subscriber.receive().map_err(|e| ServiceError::Io { service: self.service.clone(), message: format!("receive: {e:?}") })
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
        let publisher = pose_service(node, c)?.publisher_builder().create().map_err(|e| port_err(&c.poses)(format!("{e:?}")))?;
        let notifier = event(node, &c.pose_ready, c)?.notifier_builder().create().map_err(|e| port_err(&c.pose_ready)(format!("{e:?}")))?;
        let health = health_service(node, c)?.publisher_builder().create().map_err(|e| port_err(&c.health)(format!("{e:?}")))?;
        Ok(PosePort { publisher, notifier, health, service: c.poses.clone() })
    }

    pub fn publish(&self, pose: PoseMessage) -> Result<(), ServiceError> {
        let io = |m: String| ServiceError::Io { service: self.service.clone(), message: m };
        let s = self.publisher.loan_uninit().map_err(|e| io(format!("loan: {e:?}")))?;
        s.write_payload(pose).send().map_err(|e| io(format!("send: {e:?}")))?;
        self.notifier.notify().map_err(|e| io(format!("notify: {e:?}")))?;
        Ok(())
    }

    pub fn heartbeat(&self, h: HealthMessage) -> Result<(), ServiceError> {
        let io = |m: String| ServiceError::Io { service: self.service.clone(), message: m };
        let s = self.health.loan_uninit().map_err(|e| io(format!("health loan: {e:?}")))?;
        s.write_payload(h).send().map_err(|e| io(format!("health send: {e:?}")))?;
        Ok(())
    }
}

/// A consumer of poses (the replay bench, ground monitors).
pub struct PoseSink {
    pub subscriber: PoseSubscriber,
    pub listener: Listener<ipc::Service>,
    pub health: HealthSubscriber,
    service: String,
}

impl PoseSink {
    pub fn open(node: &Node<ipc::Service>, c: &ServiceConfig) -> Result<PoseSink, ServiceError> {
        let subscriber = pose_service(node, c)?.subscriber_builder().create().map_err(|e| port_err(&c.poses)(format!("{e:?}")))?;
        let listener = event(node, &c.pose_ready, c)?.listener_builder().create().map_err(|e| port_err(&c.pose_ready)(format!("{e:?}")))?;
        let health = health_service(node, c)?.subscriber_builder().create().map_err(|e| port_err(&c.health)(format!("{e:?}")))?;
        Ok(PoseSink { subscriber, listener, health, service: c.poses.clone() })
    }

    /// Waits up to `timeout` for a pose event, then returns the next pose if any.
    pub fn next(&self, timeout: Duration) -> Result<Option<PoseMessage>, ServiceError> {
        let io = |m: String| ServiceError::Io { service: self.service.clone(), message: m };
        if let Some(p) = self.subscriber.receive().map_err(|e| io(format!("receive: {e:?}")))? {
            return Ok(Some(*p));
        }
        wait_event(&self.listener, timeout, &self.service)?;
        Ok(self.subscriber.receive().map_err(|e| io(format!("receive: {e:?}")))?.map(|p| *p))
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
