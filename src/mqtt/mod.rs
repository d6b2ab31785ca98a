//! The optional MQTT output: samples, alarm transitions and the unit's status to a broker,
//! for sites where many units publish into one broker that dashboards, historians and SCADA
//! read (Mosquitto, EMQX, HiveMQ).
//!
//! ```text
//! pipeline stream --(intake: decimate per target)--> OutQueue (bounded, drop-oldest, counted)
//!     --(sender)--> Link --(driver task: rumqttc EventLoop, capped backoff)--> broker
//! alarm outbox --> MqttSink::deliver --> Link (QoS 1, Delivered on PUBACK)
//! status task --> retained <prefix>/<unit>/status; last will = retained offline
//! ```
//!
//! Topics ([`Topics`]): `<prefix>/<unit>/<target>/sample`, `<prefix>/<unit>/<target>/latest`
//! (retained), `<prefix>/<unit>/<target>/alarm`, `<prefix>/<unit>/<target>/modes` (retained,
//! with `[vibration]`), `<prefix>/<unit>/status` (retained).
//! A broker that is down or slow never blocks the tracker: samples wait in the bounded queue
//! (oldest dropped and counted when full), alarm deliveries answer `Retry` and stay in the
//! alarm outbox, and the connection is retried with capped exponential backoff.

pub mod config;
mod connection;
pub mod decimate;
pub mod error;
mod modes;
pub mod payload;
mod publisher;
pub mod queue;
mod sink;
mod stats;
pub mod tls;
pub mod topics;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use rumqttc::{LastWill, MqttOptions, QoS, TlsConfiguration, Transport};
use tokio::sync::watch;
use tokio::task::JoinHandle;

pub use config::{BrokerUrl, MqttSection};
pub use error::MqttError;
pub use payload::{StatusPayload, UnitState};
pub use sink::MqttSink;
pub use stats::{Kind, MqttHandle, MqttSnapshot};
pub use topics::Topics;

use connection::{unix_ms_now, Connector, Link};
use queue::OutQueue;
use stats::MqttStats;

/// The running MQTT output. Start it with [`MqttOutput::start`], attach the pipeline with
/// [`MqttOutput::follow`], hand [`MqttOutput::sink`] to the alarm outbox, and end it with
/// [`MqttOutput::shutdown`] (which publishes the offline status).
pub struct MqttOutput {
    link: Arc<Link>,
    queue: Arc<OutQueue>,
    section: MqttSection,
    unit: String,
    topics: Topics,
    handle: MqttHandle,
    stop: watch::Sender<bool>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
    driver: Mutex<Option<JoinHandle<()>>>,
}

fn qos(level: u8) -> QoS {
    if level == 0 {
        QoS::AtMostOnce
    } else {
        QoS::AtLeastOnce
    }
}

impl MqttOutput {
    /// Reads the password and TLS files and starts connecting (in the background: a broker
    /// that is down is retried, never an error). Must be called inside a Tokio runtime.
    /// `section` must have passed [`MqttSection::check`] (as every loaded config has).
    pub fn start(section: &MqttSection, unit: &str) -> Result<Self, MqttError> {
        let broker = section.broker()?;
        let password = section.load_password()?;
        let transport = if broker.tls {
            Transport::tls_with_config(TlsConfiguration::Rustls(tls::client_config(section)?))
        } else {
            Transport::tcp()
        };
        let client_id = section.client_id_for(unit);
        let topics = Topics::new(&section.topic_prefix, unit);
        let stats = Arc::new(MqttStats::default());
        let link = Arc::new(Link::new(stats.clone()));
        let queue = Arc::new(OutQueue::new(section.queue_capacity));
        let handle = MqttHandle {
            stats,
            queue: queue.clone(),
            broker: broker.to_string(),
            client_id: client_id.clone(),
        };
        let options = {
            let (host, port) = (broker.host.clone(), broker.port);
            let status_topic = topics.status();
            let unit = unit.to_string();
            let keepalive = Duration::from_secs(u64::from(section.keepalive_s.max(1)));
            let username = section.username.clone();
            let client_id = client_id.clone();
            move |started_ms: i64| {
                let mut o = MqttOptions::new(client_id.clone(), host.clone(), port);
                o.set_keep_alive(keepalive);
                o.set_clean_session(true);
                o.set_transport(transport.clone());
                o.set_last_will(LastWill::new(
                    status_topic.clone(),
                    StatusPayload::will(&unit, started_ms).to_vec(),
                    QoS::AtLeastOnce,
                    true,
                ));
                if let Some(user) = &username {
                    let pw = password.as_ref().map(|p| p.expose()).unwrap_or("");
                    o.set_credentials(user.clone(), pw);
                }
                o
            }
        };
        let connector = Connector {
            options: Box::new(options),
            connect_timeout_s: u64::from(section.connect_timeout_s.max(1)),
            retry_initial: Duration::from_secs_f64(section.retry_initial_s),
            retry_max: Duration::from_secs_f64(section.retry_max_s),
            broker: broker.to_string(),
        };
        let driver = tokio::spawn(connection::drive(link.clone(), connector));
        let stop = watch::channel(false).0;
        let sender = tokio::spawn(publisher::send(
            queue.clone(),
            link.clone(),
            stop.subscribe(),
        ));
        tracing::info!(broker = %broker, client_id = %client_id, prefix = %section.topic_prefix,
            "MQTT output starting");
        Ok(Self {
            link,
            queue,
            section: section.clone(),
            unit: unit.to_string(),
            topics,
            handle,
            stop,
            tasks: Mutex::new(vec![sender]),
            driver: Mutex::new(Some(driver)),
        })
    }

    /// Publishes the pipeline's samples and the unit's status from now on.
    pub fn follow(&self, pipeline: crate::pipeline::Handle) {
        let s = &self.section;
        let intake = publisher::Intake {
            queue: self.queue.clone(),
            link: self.link.clone(),
            topics: self.topics.clone(),
            unit: self.unit.clone(),
            qos_samples: qos(s.qos_samples),
            sample_rate_hz: s.sample_rate_hz,
            latest_rate_hz: s.retain_latest.then_some(s.latest_rate_hz),
        };
        let intake = tokio::spawn(intake.run(pipeline.clone(), self.stop.subscribe()));
        let status = tokio::spawn(publisher::status(
            self.link.clone(),
            pipeline,
            self.handle.clone(),
            self.topics.status(),
            self.unit.clone(),
            Duration::from_secs_f64(s.status_interval_s),
            self.stop.subscribe(),
        ));
        let mut tasks = self.tasks.lock().unwrap_or_else(|p| p.into_inner());
        tasks.push(intake);
        tasks.push(status);
    }

    /// Counters for health and `/metrics`.
    pub fn handle(&self) -> MqttHandle {
        self.handle.clone()
    }

    /// The alarm delivery channel (id `mqtt`) for the alarm outbox.
    pub fn sink(&self) -> MqttSink {
        MqttSink {
            link: self.link.clone(),
            topics: self.topics.clone(),
            ack_timeout: Duration::from_secs_f64(self.section.ack_timeout_s),
        }
    }

    /// The unit's topics.
    pub fn topics(&self) -> &Topics {
        &self.topics
    }

    /// Stops publishing, sets the retained status offline (waiting for its PUBACK), sends
    /// DISCONNECT and ends the connection task; gives up on each step at `deadline`.
    /// Later calls return at once.
    pub async fn shutdown(&self, deadline: Duration) {
        let Some(driver) = self.driver.lock().unwrap_or_else(|p| p.into_inner()).take() else {
            return;
        };
        let t0 = tokio::time::Instant::now();
        self.stop.send_replace(true);
        let tasks = std::mem::take(&mut *self.tasks.lock().unwrap_or_else(|p| p.into_inner()));
        for t in tasks {
            let abort = t.abort_handle();
            if tokio::time::timeout_at(t0 + deadline, t).await.is_err() {
                abort.abort();
            }
        }
        self.link.close();
        let body =
            StatusPayload::shutdown(&self.unit, self.link.stats.online_since_ms(), unix_ms_now())
                .to_vec();
        let offline = self.link.publish(
            &self.topics.status(),
            QoS::AtLeastOnce,
            true,
            body,
            Kind::Status,
            true,
        );
        match offline {
            Ok(Some(ack)) => match tokio::time::timeout_at(t0 + deadline, ack).await {
                Ok(Ok(Ok(()))) => tracing::info!("MQTT status set offline"),
                _ => {
                    tracing::warn!("MQTT offline status not acknowledged; the last will covers it")
                }
            },
            _ => tracing::info!(
                "MQTT offline status not sent (not connected or busy); the last will covers it"
            ),
        }
        self.link.disconnect();
        let abort = driver.abort_handle();
        if tokio::time::timeout_at(t0 + deadline, driver)
            .await
            .is_err()
        {
            abort.abort();
        }
    }
}
