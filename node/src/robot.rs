//! One robot's wheels: inverse kinematics from its ξ_i, the drive layer (simulated Elmo drives on
//! an in-process bus, SocketCAN, or a socketcand server), and forward kinematics from what the drives measure.

use crate::clock::MasterTime;
use crate::wheel_faults::{FaultClassifier, InjectedFault, WheelAxes};
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::inverse::{IkConfig, InverseKinematics, SteeringState, WheelSetpoint};
use mprd_common::messages::WheelSample;
use mprd_common::twist::wrap_angle;
use mprd_common::{RobotModel, Twist, WheelMode};
use mprd_drive::can_log::CanLogTap;
use mprd_drive::canopen;
use mprd_drive::client::DriveFault;
use mprd_drive::driver::{DriverConfig, DriverError, WheelCellDriver, WheelCommand};
use mprd_drive::heartbeat::HeartbeatProducer;
use mprd_drive::sim::SimFault;
use mprd_drive::sim::{spawn_axis, LightBarrier, SimAxisConfig, SimAxisHandle};
#[cfg(target_os = "linux")]
use mprd_drive::socketcan_bus::SocketCanBus;
use mprd_drive::socketcand::{SocketcandAddress, SocketcandBus};
use mprd_drive::virtual_bus::{VirtualBus, VirtualEndpoint};
use std::sync::Arc;
use std::time::Duration;
use tokio::time::Instant;

/// Which drives a node commands.
#[derive(Debug, Clone, PartialEq)]
pub enum DriveSpec {
    /// Simulated Elmo drives on an in-process virtual CAN bus at 1 Mbit/s, with the faults to
    /// inject into them during the drive.
    Sim(Vec<InjectedFault>),
    /// A SocketCAN interface.
    SocketCan(String),
    /// A bus on a socketcand server (`mprd-can-hub`, or socketcand on a remote machine).
    Socketcand(SocketcandAddress),
}

impl DriveSpec {
    /// Parses `sim`, `socketcan:IFACE` or `socketcand:HOST:PORT:CHANNEL`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s.split_once(':') {
            None if s == "sim" => Ok(DriveSpec::Sim(Vec::new())),
            Some(("socketcan", iface)) if !iface.is_empty() => Ok(DriveSpec::SocketCan(iface.to_string())),
            Some(("socketcand", address)) => SocketcandAddress::parse(address)
                .map(DriveSpec::Socketcand)
                .map_err(|e| format!("--drive socketcand:{e}")),
            _ => Err(format!("--drive '{s}': expected 'sim', 'socketcan:IFACE' or 'socketcand:HOST:PORT:CHANNEL'")),
        }
    }

    /// The interface name a CAN log gives this bus's frames: `sim` for simulated drives, else
    /// the interface's.
    pub fn channel(&self) -> &str {
        match self {
            DriveSpec::Sim(_) => "sim",
            DriveSpec::SocketCan(iface) => iface,
            DriveSpec::Socketcand(a) => &a.channel,
        }
    }

    /// The spec with `faults` (`--sim-fault WHEEL:AT_S:KIND`) to inject: simulated drives only.
    pub fn with_faults(self, faults: &[String]) -> Result<Self, String> {
        let parsed = faults.iter().map(|f| InjectedFault::parse(f)).collect::<Result<Vec<_>, _>>()?;
        match self {
            DriveSpec::Sim(mut list) => {
                list.extend(parsed);
                Ok(DriveSpec::Sim(list))
            }
            other if parsed.is_empty() => Ok(other),
            _ => Err("--sim-fault needs --drive sim: faults are injected into simulated drives".into()),
        }
    }
}

enum Driver {
    Sim(Box<WheelCellDriver<VirtualEndpoint>>),
    Socketcand(Box<WheelCellDriver<SocketcandBus>>),
    #[cfg(target_os = "linux")]
    Can(Box<WheelCellDriver<SocketCanBus>>),
}

macro_rules! driver {
    ($self:ident, $d:ident => $e:expr) => {
        match &mut $self.driver {
            Driver::Sim($d) => $e,
            Driver::Socketcand($d) => $e,
            #[cfg(target_os = "linux")]
            Driver::Can($d) => $e,
        }
    };
}

/// The driver configuration a node uses for cycle time `cycle`, writing `lead_rows` rows
/// ahead of the one the drive reads next (`Settings::lead_rows`), its drives consuming the
/// node's heartbeat with consumer time `heartbeat_consumer` (`None`: the default,
/// [`mprd_drive::heartbeat::default_consumer_time`]).
pub fn driver_config(cycle: Duration, lead_rows: u32, heartbeat_consumer: Option<Duration>) -> DriverConfig {
    let mut cfg = DriverConfig::new(cycle);
    cfg.reference_speed = 2.0;
    cfg.lead_rows = lead_rows as u64;
    if let Some(consumer) = heartbeat_consumer {
        cfg.heartbeat_consumer = consumer;
    }
    cfg.answer_timeout = Duration::from_millis(50);
    cfg
}

/// How far ahead (in cycles) the steering row leads the IK's angle: half a cycle. A table row
/// holds the steering angle at the row's time, but a wheel's row adds the cycle's whole step, so
/// the wheel rolls at the cycle's speed across the segment that ends there, while its steering
/// moves from the previous row's angle to this one: it would roll half a cycle behind its own
/// steering command (on a car-like formation, 0.5° in the clothoids, 5 mm of formation figure
/// over the test path). Leading the steering row by half a cycle makes the mean angle over the
/// segment the IK's angle. Applied only while the wheels roll.
pub const STEERING_LEAD: f64 = 0.5;

/// The lead (rad) of wheel setpoint `now`'s steering row ([`STEERING_LEAD`]): towards where the
/// IK takes the wheel in the next cycle (`next`, when that cycle's twist is known), else along
/// its steering rate. No lead while the wheels stand: a steering move with nothing rolling has no
/// rolling to keep in step with. Leading towards the next angle rather than along the rate never
/// overshoots a rate-limited move's stop.
pub fn steering_lead(now: &WheelSetpoint, next: Option<&WheelSetpoint>, roll: bool, dt: f64) -> f64 {
    if !roll {
        return 0.0;
    }
    match next {
        Some(n) => STEERING_LEAD * (n.drive_angle - now.drive_angle),
        None => STEERING_LEAD * now.beta_rate * dt,
    }
}

/// The simulated Elmo axes of `model`'s wheels, (drive, steering) per wheel: every drive clock
/// off and drifting by its own amount, every steering axis with its light barrier. The same in
/// a node's own process and in `mprd-drive-sim`. An error names a wheel without node ids.
pub fn sim_axis_configs(model: &RobotModel) -> Result<Vec<(SimAxisConfig, SimAxisConfig)>, String> {
    let k = model.drive.steer_counts_per_rev / std::f64::consts::TAU;
    let mut axes = Vec::with_capacity(model.wheels.len());
    for (i, w) in model.wheels.iter().enumerate() {
        let (Some(d), Some(s)) = (w.drive_node, w.steer_node) else {
            return Err(format!("wheel {} needs drive_node and steer_node", w.id));
        };
        let mut drive = SimAxisConfig::new(d);
        drive.profile = w.drive_axis_profile(&model.drive);
        drive.clock_offset_us = 150_000.0 * (i as f64 + 1.0);
        drive.clock_drift_ppm = 40.0;
        let mut steer = SimAxisConfig::new(s);
        steer.profile = w.steer_axis_profile(&model.drive);
        steer.clock_offset_us = -120_000.0 * (i as f64 + 1.0);
        steer.clock_drift_ppm = -30.0;
        steer.light_barrier = Some(LightBarrier {
            at: (0.2 + 0.05 * i as f64) * k,
            width: 0.05 * k,
            period: model.drive.steer_counts_per_rev,
        });
        axes.push((drive, steer));
    }
    Ok(axes)
}

/// |drive − master| at SYNC (µs) below which a drive on a socketcand bus counts as locked:
/// socketcand does not say when a frame was on the bus, so the SYNC's time stamp is when it was
/// handed to TCP, and the time it then takes to reach the bus varies by tens to hundreds of µs.
pub const SOCKETCAND_LOCK_THRESHOLD_US: f64 = 2000.0;

/// What one cycle did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Rows the drives read before they were written.
    pub underruns: u64,
    /// Cycles of motion the robot lost this cycle (the most rows any one axis held or replayed).
    pub rows_lost: u64,
    /// Odometry twist of the robot (own frame).
    pub odometry: Twist,
}

/// The simulated drives' own thread: a single-threaded tokio runtime on which the virtual bus
/// and the simulated axes tick, real-time one priority below the cycle thread (which preempts
/// it: real drives never share its CPU). Ends when dropped.
struct SimThread {
    handle: tokio::runtime::Handle,
    _stop: tokio::sync::oneshot::Sender<()>,
}

impl SimThread {
    fn spawn(rt_priority: i32) -> Result<Self, DriverError> {
        let (handle_tx, handle_rx) = std::sync::mpsc::channel();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        std::thread::Builder::new()
            .name("mprd-sim-drives".into())
            .spawn(move || {
                // One below the cycle thread: the cycle preempts the simulation, as it would never
                // share a CPU with real drives.
                let _ = crate::realtime::make_thread_realtime((rt_priority - 1).max(0));
                match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                    Ok(rt) => {
                        let _ = handle_tx.send(Ok(rt.handle().clone()));
                        rt.block_on(async move {
                            let _ = stop_rx.await;
                        });
                    }
                    Err(e) => {
                        let _ = handle_tx.send(Err(e.to_string()));
                    }
                }
            })
            .map_err(|e| DriverError::Config(format!("cannot start the simulated drives' thread: {e}")))?;
        let handle = handle_rx
            .recv()
            .map_err(|_| DriverError::Config("the simulated drives' thread did not start".into()))?
            .map_err(|e| DriverError::Config(format!("the simulated drives' runtime: {e}")))?;
        Ok(SimThread { handle, _stop: stop_tx })
    }
}

/// One robot's wheels.
pub struct RobotDrive {
    model: RobotModel,
    ik: InverseKinematics,
    state: SteeringState,
    next: SteeringState,
    driver: Driver,
    sims: Vec<(SimAxisHandle, SimAxisHandle)>,
    commands: Vec<WheelCommand>,
    measured: Vec<WheelMeasurement>,
    samples: Vec<WheelSample>,
    dt: f64,
    faults: Vec<String>,
    /// Classifies the drives' faults into wheel modes.
    classifier: FaultClassifier,
    /// Faults to inject into the simulated drives: (wheel index, fault, injected yet).
    injections: Vec<(usize, InjectedFault, bool)>,
    bus: Option<VirtualBus>,
    /// Whether `samples` hold a previous cycle's measurement.
    sampled: bool,
    /// Stale rows the simulated drives had replayed at the last check.
    stale_seen: u64,
    /// Bus busy time at the last [`RobotDrive::bus_load`] reading.
    busy_mark: Duration,
    /// The node's heartbeat on the drives' bus (stops when dropped).
    _heartbeat: HeartbeatProducer,
    /// Where the simulated drives run (declared last: dropped after the handles above).
    _sim_thread: Option<SimThread>,
}

impl RobotDrive {
    /// The drives of `model` (every wheel needs drive and steering node ids) on `spec`, driven
    /// with `cfg` ([`driver_config`]: cycle time, lead rows, heartbeat consumer time) on the
    /// master's time base; simulated drives tick on a thread of their own under `SCHED_FIFO` at
    /// `rt_priority` (0: normal scheduling). Every frame on the bus goes to `can_log`, if given.
    /// The node's heartbeat goes on the bus from a task on the calling runtime (the cycle's).
    pub fn new(
        model: &RobotModel,
        spec: &DriveSpec,
        cfg: DriverConfig,
        time: Arc<MasterTime>,
        rt_priority: i32,
        can_log: Option<CanLogTap>,
    ) -> Result<Self, DriverError> {
        let cycle = cfg.cycle;
        let beat = mprd_drive::heartbeat::producer_period(cfg.heartbeat_consumer);
        let heartbeat: HeartbeatProducer;
        let mut sims = Vec::new();
        let mut sim_thread = None;
        let mut injections = Vec::new();
        let (driver, bus) = match spec {
            DriveSpec::Sim(faults) => {
                for f in faults {
                    let Some(i) = model.wheels.iter().position(|w| w.id == f.wheel) else {
                        return Err(DriverError::Config(format!(
                            "--sim-fault: robot '{}' has no wheel {}",
                            model.name, f.wheel
                        )));
                    };
                    injections.push((i, *f, false));
                }
                let configs = sim_axis_configs(model).map_err(DriverError::Config)?;
                let thread = sim_thread.insert(SimThread::spawn(rt_priority)?);
                let bus = {
                    // The bus's scheduler and every axis are spawned on the simulation's thread.
                    let _on_sim_thread = thread.handle.enter();
                    let bus = VirtualBus::new(1_000_000);
                    for (drive, steer) in configs {
                        sims.push((spawn_axis(&bus, drive), spawn_axis(&bus, steer)));
                    }
                    bus
                };
                // The node's heartbeat runs on this (the cycle's) thread.
                heartbeat = HeartbeatProducer::spawn(bus.endpoint(), cfg.heartbeat_node, beat);
                let mut d = WheelCellDriver::new(bus.endpoint(), model, cfg)?;
                d.bus().set_time_base(time);
                if let Some(tap) = can_log {
                    d.bus().set_log(tap);
                }
                (Driver::Sim(Box::new(d)), Some(bus))
            }
            DriveSpec::Socketcand(address) => {
                // Bounded: connecting and the handshake take at most socketcand::HANDSHAKE_TIMEOUT.
                let can = SocketcandBus::connect(address).map_err(|e| DriverError::Config(e.to_string()))?;
                // The heartbeat on a connection of its own (socketcand passes every client's
                // frames to the bus and to the other clients).
                let beats = SocketcandBus::connect(address).map_err(|e| DriverError::Config(e.to_string()))?;
                heartbeat = HeartbeatProducer::spawn(beats, cfg.heartbeat_node, beat);
                let mut cfg = cfg;
                cfg.lock_threshold_us = SOCKETCAND_LOCK_THRESHOLD_US;
                let mut d = WheelCellDriver::new(can, model, cfg)?;
                d.bus().set_time_base(time);
                if let Some(tap) = can_log {
                    d.bus().set_log(tap);
                }
                (Driver::Socketcand(Box::new(d)), None)
            }
            #[cfg(target_os = "linux")]
            DriveSpec::SocketCan(iface) => {
                let can = SocketCanBus::open(iface).map_err(|e| DriverError::Config(e.to_string()))?;
                // The heartbeat on a socket of its own (the kernel passes its frames to the bus).
                let beats = SocketCanBus::open(iface).map_err(|e| DriverError::Config(e.to_string()))?;
                heartbeat = HeartbeatProducer::spawn(beats, cfg.heartbeat_node, beat);
                let mut d = WheelCellDriver::new(can, model, cfg)?;
                d.bus().set_time_base(time);
                if let Some(tap) = can_log {
                    d.bus().set_log(tap);
                }
                (Driver::Can(Box::new(d)), None)
            }
            #[cfg(not(target_os = "linux"))]
            DriveSpec::SocketCan(_) => return Err(DriverError::Config("SocketCAN needs Linux".into())),
        };
        let ik = InverseKinematics::new(model, IkConfig::default());
        let state = ik.initial_state();
        let n = model.wheels.len();
        let axes = model
            .wheels
            .iter()
            .map(|w| match (w.drive_node, w.steer_node) {
                (Some(drive), Some(steer)) => Some(WheelAxes { drive, steer }),
                _ => None,
            })
            .collect();
        Ok(RobotDrive {
            model: model.clone(),
            next: state.clone(),
            state,
            ik,
            driver,
            sims,
            commands: vec![WheelCommand::default(); n],
            measured: vec![WheelMeasurement::default(); n],
            samples: model
                .wheels
                .iter()
                .map(|w| WheelSample { id: w.id, mode: w.mode, mode_beta: w.beta, ..WheelSample::default() })
                .collect(),
            dt: cycle.as_secs_f64(),
            faults: Vec::new(),
            classifier: FaultClassifier::new(axes),
            injections,
            bus,
            sampled: false,
            stale_seen: 0,
            busy_mark: Duration::ZERO,
            _heartbeat: heartbeat,
            _sim_thread: sim_thread,
        })
    }

    /// The robot's model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Parameterises the drives and locks their clocks; returns a summary.
    pub async fn init(&mut self) -> Result<String, DriverError> {
        let report = driver!(self, d => d.init().await)?;
        let worst = report.clocks.iter().map(|c| c.residual_us).fold(0.0, f64::max);
        self.state = self.ik.initial_state();
        let csp =
            self.model.axis_profiles().filter(|(_, p, _)| *p == mprd_common::model::DriveProfile::Cia402Csp).count();
        let locked =
            format!("{} drives locked in {} pairs (residual ≤ {worst:.1} µs)", report.clocks.len(), report.pairs);
        Ok(match (report.clocks.len(), csp) {
            (_, 0) => locked,
            (0, _) => format!("{csp} CiA 402 CSP drives enabled (they act on SYNC: no clock to lock)"),
            _ => format!("{locked}, {csp} CiA 402 CSP drives enabled"),
        })
    }

    /// References every steering axis.
    pub async fn reference(&mut self) -> Result<(), DriverError> {
        driver!(self, d => d.reference().await)?;
        self.state = self.ik.initial_state();
        Ok(())
    }

    /// What the drives are doing, or did last (init, reference or arm and their step).
    pub fn phase(&self) -> &'static str {
        match &self.driver {
            Driver::Sim(d) => d.phase(),
            Driver::Socketcand(d) => d.phase(),
            #[cfg(target_os = "linux")]
            Driver::Can(d) => d.phase(),
        }
    }

    /// Arms the time-triggered begin at master µs `at_us`.
    pub async fn arm(&mut self, at_us: u64) -> Result<(), DriverError> {
        self.sampled = false;
        driver!(self, d => d.arm_start(at_us).await)
    }

    /// When cycle `k` after the armed begin runs.
    pub fn cycle_instant(&mut self, k: u64) -> Option<Instant> {
        driver!(self, d => d.cycle_instant(k))
    }

    /// Injects the simulated faults that are due `drive_s` seconds after the drive's start
    /// (`None`: not started).
    pub fn inject_due(&mut self, drive_s: Option<f64>) {
        let Some(t) = drive_s else { return };
        for (i, f, done) in self.injections.iter_mut().filter(|(_, f, done)| !*done && t >= f.at_s) {
            *done = true;
            let Some((drive, steer)) = self.sims.get(*i) else { continue };
            match f.kind {
                WheelMode::SteerBlocked => steer.set_fault(SimFault::Blocked),
                WheelMode::WheelBlocked => drive.set_fault(SimFault::Blocked),
                _ => {
                    // Both amplifiers off: an EMCY from each, the motors give no torque.
                    drive.set_fault(SimFault::DriveFault(AMPLIFIER_OFF));
                    steer.set_fault(SimFault::DriveFault(AMPLIFIER_OFF));
                }
            }
            tracing::warn!("{}: simulated fault: wheel {} {} at {t:.2} s", self.model.name, f.wheel, f.kind.name());
        }
    }

    /// Puts wheel `i` in `mode` (the drives said so): the IK and the odometry treat it by its
    /// mode from the next cycle on, blocked at the angle it stands at.
    fn apply_mode(&mut self, i: usize, mode: WheelMode) {
        let beta = self.samples.get(i).map_or(0.0, |s| s.beta_actual);
        let wheel = self.model.wheels[i].with_fault(mode, beta);
        tracing::warn!(
            "{}: wheel {} is now {} (steering at {:.1}°)",
            self.model.name,
            wheel.id,
            wheel.mode.name(),
            beta.to_degrees()
        );
        self.ik.set_wheel(i, &wheel);
        self.model.wheels[i] = wheel;
    }

    /// One cycle: IK for `xi` (own frame; `None` holds), rolling only if `roll`, then the drives'
    /// cycle and the odometry from what they measured. `next_xi` is the next cycle's twist if it
    /// is known already (the steering rows lead towards it, [`STEERING_LEAD`]).
    pub async fn step(&mut self, xi: Option<Twist>, next_xi: Option<Twist>, roll: bool) -> Result<Step, DriverError> {
        let xi = xi.unwrap_or(Twist::ZERO);
        let report = self.ik.solve(&self.state, xi, self.dt, &mut self.next);
        if report.is_err() {
            // Impossible for a finite twist and sized buffers; hold rather than fail.
            self.next.clone_from(&self.state);
        }
        std::mem::swap(&mut self.state, &mut self.next);
        // `next` is free until the next cycle's solve: it holds where the IK will take each
        // wheel in the next cycle, if that cycle's twist is known.
        let ahead = roll
            && next_xi.is_some_and(|n| {
                self.ik.solve(&self.state, n, self.dt, &mut self.next).is_ok()
                    && self.next.flipped == self.state.flipped
            });
        for (i, (c, s)) in self.commands.iter_mut().zip(&self.state.wheels).enumerate() {
            let lead = steering_lead(s, self.next.wheels.get(i).filter(|_| ahead), roll, self.dt);
            *c = WheelCommand { drive_angle: s.drive_angle + lead, omega: if roll { s.omega } else { 0.0 } };
        }
        let r = driver!(self, d => d.cycle(Some(&self.commands)).await)?;
        // Borrow the driver's actual values in place (no per-cycle copy).
        let actuals: &[mprd_drive::driver::WheelActual] = match &self.driver {
            Driver::Sim(d) => d.actuals(),
            Driver::Socketcand(d) => d.actuals(),
            #[cfg(target_os = "linux")]
            Driver::Can(d) => d.actuals(),
        };
        let sampled = self.sampled;
        self.sampled = true;
        for (((sample, (m, s)), a), c) in self
            .samples
            .iter_mut()
            .zip(self.measured.iter_mut().zip(&self.state.wheels))
            .zip(actuals)
            .zip(&self.commands)
        {
            // The wheel rolled between the previous sample and this one: in the direction of
            // the mean of the two steering angles.
            let beta_mean =
                if sampled { sample.beta_actual + 0.5 * wrap_angle(a.beta - sample.beta_actual) } else { a.beta };
            *sample = WheelSample {
                id: s.id,
                beta_set: s.beta + (c.drive_angle - s.drive_angle),
                omega_set: c.omega,
                beta_actual: a.beta,
                omega_actual: a.omega,
                beta_mean,
                mode: sample.mode,
                mode_beta: sample.mode_beta,
            };
            *m = WheelMeasurement { beta: beta_mean, omega: a.omega };
        }
        let mut missed_heartbeat = None;
        while let Some(f) = driver!(self, d => d.take_fault()) {
            if self.faults.len() < 64 {
                self.faults.push(describe(&f));
            }
            // A drive that missed this node's heartbeat has quick-stopped on its own: the robot
            // no longer follows, whatever the other drives do.
            if let DriveFault::Emergency { node, emergency } = f {
                if emergency.code == canopen::EMCY_HEARTBEAT {
                    missed_heartbeat.get_or_insert(node);
                    continue;
                }
            }
            // An axis whose drive is off gets no more rows (and is not checked).
            if let DriveFault::Emergency { node, emergency } = f {
                if emergency.code != 0 {
                    driver!(self, d => d.retire(node));
                }
            }
            if let DriveFault::State { node, .. } = f {
                driver!(self, d => d.retire(node));
            }
            // Never ignored: a fault of a wheel's drive changes how the wheel is treated.
            if let Some((i, mode)) = self.classifier.note(&f) {
                self.apply_mode(i, mode);
                if let Some(s) = self.samples.get_mut(i) {
                    s.mode = self.model.wheels[i].mode;
                    s.mode_beta = self.model.wheels[i].beta;
                }
            }
        }
        // The simulator knows what a real drive would not tell: rows it replayed from the
        // previous lap (the driver's counters should have seen every one).
        let stale: u64 = self.sims.iter().map(|(d, s)| d.observe().stale_rows + s.observe().stale_rows).sum();
        if stale > self.stale_seen {
            self.stale_seen = stale;
            if self.faults.len() < 64 {
                self.faults.push(format!("simulated drives replayed {stale} stale rows so far"));
            }
        }
        if let Some(node) = missed_heartbeat {
            let consumer_ms = driver!(self, d => d.config().heartbeat_consumer.as_millis()) as u64;
            return Err(DriverError::HeartbeatMissed { node, consumer_ms });
        }
        let odometry = forward(&self.model.wheels, &self.measured).map(|e| e.twist).unwrap_or(Twist::ZERO);
        Ok(Step { underruns: r.underruns, rows_lost: r.rows_lost, odometry })
    }

    /// The wheel samples of the last cycle.
    pub fn samples(&self) -> &[WheelSample] {
        &self.samples
    }

    /// Faults reported so far.
    pub fn faults(&self) -> &[String] {
        &self.faults
    }

    /// Stops every motion and switches the motors off.
    pub async fn stop(&mut self) -> Result<(), DriverError> {
        driver!(self, d => d.stop().await)
    }

    /// The fraction of `interval` the (simulated) CAN bus was busy since the previous call;
    /// `None` on a real bus, whose load the node cannot observe.
    pub fn bus_load(&mut self, interval: Duration) -> Option<f64> {
        let busy = self.bus.as_ref()?.stats().busy;
        let load = busy.saturating_sub(self.busy_mark).as_secs_f64() / interval.as_secs_f64().max(1e-9);
        self.busy_mark = busy;
        Some(load)
    }

    /// The earliest instant at which a simulated drive began its table motion, or at which the
    /// CiA 402 CSP drives began the drive (the SYNC of its first cycle).
    pub fn began_at(&self) -> Option<Instant> {
        let sims = self.sims.iter().flat_map(|(d, s)| [d.observe().began_at, s.observe().began_at]).flatten();
        let csp = match &self.driver {
            Driver::Sim(d) => d.csp_began_at(),
            Driver::Socketcand(d) => d.csp_began_at(),
            #[cfg(target_os = "linux")]
            Driver::Can(d) => d.csp_began_at(),
        };
        sims.chain(csp).min()
    }
}

/// The EMCY code the simulation sends when it switches a wheel's amplifiers off (any code but
/// 0, the error reset, says the drive has faulted).
const AMPLIFIER_OFF: u16 = 0x5441;

fn describe(f: &DriveFault) -> String {
    match f {
        DriveFault::Emergency { node, emergency } => format!("node {node}: EMCY {:04X}", emergency.code),
        DriveFault::State { node, state } => format!("node {node}: NMT state {state:?}"),
        DriveFault::FollowingError { node, error_counts } => {
            format!("node {node}: following error {error_counts} counts")
        }
        DriveFault::Underrun { node, missing_rows } => format!("node {node}: PT underrun, {missing_rows} rows"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setpoint(drive_angle: f64, beta_rate: f64) -> WheelSetpoint {
        WheelSetpoint {
            id: 1,
            beta: drive_angle,
            beta_rate,
            beta_target: drive_angle,
            omega: 1.0,
            drive_angle,
            sliding: 0.0,
            driven: true,
        }
    }

    #[test]
    fn the_steering_row_leads_half_way_to_the_next_angle_and_never_past_a_stop() {
        let dt = 0.02;
        let now = setpoint(1.0, 2.0);
        // Towards the next cycle's angle, half of the way.
        assert!((steering_lead(&now, Some(&setpoint(1.04, 2.0)), true, dt) - 0.02).abs() < 1e-12);
        // A rate-limited move that stops here: no lead past its end, though its rate is high.
        assert_eq!(steering_lead(&now, Some(&setpoint(1.0, 0.0)), true, dt), 0.0);
        // The next twist unknown: along the rate.
        assert!((steering_lead(&now, None, true, dt) - 0.02).abs() < 1e-12);
        // Wheels standing: no lead.
        assert_eq!(steering_lead(&now, Some(&setpoint(1.04, 2.0)), false, dt), 0.0);
        assert_eq!(steering_lead(&now, None, false, dt), 0.0);
    }
}
