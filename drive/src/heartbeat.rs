//! The node's own CANopen heartbeat (CiA 301 heartbeat producer) and the consumer time its
//! drives are given (object 0x1016): while the node runs, its heartbeat is on the bus; when the
//! node dies or its process is held, the heartbeat stops and every drive quick-stops on its
//! own after the consumer time.
//!
//! The producer is a task with a bus endpoint of its own (a second endpoint of the virtual bus,
//! a second socketcand connection, a second SocketCAN socket), on the runtime of the node's
//! control cycle: the heartbeat stops when the cycle's thread stops.

use crate::bus::CanBus;
use crate::canopen::{self, NmtState};
use std::time::Duration;
use tokio::task::JoinHandle;

/// The shortest consumer time (ms): below it a busy machine's scheduling alone trips the drives.
pub const MIN_CONSUMER_MS: u64 = 30;

/// Heartbeats per consumer time: the drives tolerate a node held for four fifths of it.
pub const BEATS_PER_CONSUMER_TIME: u32 = 5;

/// The least consumer time for cycle time `cycle`: three cycles, and at least
/// [`MIN_CONSUMER_MS`].
pub fn default_consumer_time(cycle: Duration) -> Duration {
    (cycle * 3).max(Duration::from_millis(MIN_CONSUMER_MS))
}

/// The producer period for consumer time `consumer`
/// (a [`BEATS_PER_CONSUMER_TIME`]th of it, at least 1 ms).
pub fn producer_period(consumer: Duration) -> Duration {
    (consumer / BEATS_PER_CONSUMER_TIME).max(Duration::from_millis(1))
}

/// A running heartbeat producer; it stops when dropped.
pub struct HeartbeatProducer {
    task: JoinHandle<()>,
}

impl HeartbeatProducer {
    /// Starts producing `node`'s heartbeat (state operational) every `period` on `endpoint`, on
    /// the current tokio runtime. A period missed while the runtime was held is skipped, not
    /// caught up in a burst: the drives see the gap the node really had.
    pub fn spawn<B: CanBus + 'static>(endpoint: B, node: u8, period: Duration) -> Self {
        let task = tokio::spawn(async move {
            let mut beat = tokio::time::interval(period);
            beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                beat.tick().await;
                if let Err(e) = endpoint.send(canopen::heartbeat(node, NmtState::Operational)).await {
                    tracing::warn!("heartbeat of node {node}: its bus failed ({e}); the drives will stop on their own");
                    return;
                }
            }
        });
        HeartbeatProducer { task }
    }

    /// Whether the producer has stopped (its bus failed).
    pub fn stopped(&self) -> bool {
        self.task.is_finished()
    }
}

impl Drop for HeartbeatProducer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::virtual_bus::VirtualBus;

    #[test]
    fn consumer_time_is_three_cycles_and_at_least_thirty_ms() {
        assert_eq!(default_consumer_time(Duration::from_millis(4)), Duration::from_millis(30));
        assert_eq!(default_consumer_time(Duration::from_millis(10)), Duration::from_millis(30));
        assert_eq!(default_consumer_time(Duration::from_millis(20)), Duration::from_millis(60));
        assert_eq!(producer_period(Duration::from_millis(60)), Duration::from_millis(12));
        assert_eq!(producer_period(Duration::from_millis(2)), Duration::from_millis(1));
    }

    #[tokio::test]
    async fn the_producer_beats_until_dropped() {
        let bus = VirtualBus::new(1_000_000);
        let mut listener = bus.endpoint();
        let producer = HeartbeatProducer::spawn(bus.endpoint(), 127, Duration::from_millis(2));
        for _ in 0..3 {
            let tf = tokio::time::timeout(Duration::from_secs(1), listener.recv()).await;
            let f = tf.ok().and_then(Result::ok).map(|tf| tf.frame);
            assert_eq!(f.map(|f| (f.id(), f.data().to_vec())), Some((0x77F, vec![0x05])));
        }
        assert!(!producer.stopped());
        drop(producer);
        // Frames already sent may still arrive; then nothing.
        while tokio::time::timeout(Duration::from_millis(20), listener.recv()).await.is_ok() {}
        assert!(tokio::time::timeout(Duration::from_millis(20), listener.recv()).await.is_err());
    }
}
