//! `mprd-host teleop`: drive a formation by hand (SPEC §7 "gamepad" mode). The fleet must be
//! driving with teleop settings (`teleop = { … }` in the settings file, then init, reference,
//! align, start). Inputs go to the master on `mprd/<fleet>/teleop/<operator>` at a fixed rate, each with a
//! sequence number and the host's time stamp; the master turns the newest into ξ_m of a cycle
//! `lookahead` cycles ahead, so every robot executes it at the same master time, and brakes to a
//! stop when inputs stop arriving (the host is the dead man's switch). One operator at a time
//! holds the teleop lease (`mprd_node::runtime::lease`); this tool follows the master's word on
//! it (`mprd/<fleet>/lease/teleop`) and ends, saying who, when another operator takes it over
//! or holds it.
//!
//! Sources: the keyboard (a terminal in raw mode), a script of timed twists (`--script`), or a
//! gamepad (`--gamepad`, with the cargo feature `gamepad`).

use crate::fleet_cmd::{master_state, FleetArgs};
use anyhow::{anyhow, bail, Context, Result};
use mprd_common::messages::{LeaseChange, LeaseHolder, NodeState, TeleopCommand, TeleopLease};
use mprd_node::keys;
use mprd_node::wire;
use std::io::Write;
use std::time::{Duration, Instant};

/// One step of a teleop script: from `at_s` on, command `xi` (or end the drive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptStep {
    /// Time (s) from the start of the script.
    pub at_s: f64,
    /// ξ_m (ẋ m/s, ẏ m/s, θ̇ rad/s).
    pub xi: [f64; 3],
    /// End the drive here.
    pub end: bool,
}

/// Parses a script: lines `T VX VY W` or `T end` (times in s, increasing); `#` comments.
pub fn parse_script(text: &str, origin: &str) -> Result<Vec<ScriptStep>> {
    let mut steps: Vec<ScriptStep> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        let number = |w: &str| -> Result<f64> {
            w.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| anyhow!("{origin}: line {}: '{w}' is not a finite number", n + 1))
        };
        let at_s = number(words[0])?;
        let step = match words.as_slice() {
            [_, "end"] => ScriptStep { at_s, xi: [0.0; 3], end: true },
            [_, vx, vy, w] => ScriptStep { at_s, xi: [number(vx)?, number(vy)?, number(w)?], end: false },
            _ => bail!("{origin}: line {}: expected 'T VX VY W' or 'T end', got '{line}'", n + 1),
        };
        if steps.last().is_some_and(|s| s.at_s > at_s) || at_s < 0.0 {
            bail!("{origin}: line {}: times must start at 0 or later and increase", n + 1);
        }
        steps.push(step);
    }
    if !steps.iter().any(|s| s.end) {
        bail!("{origin}: the script never ends the drive (add a line 'T end')");
    }
    Ok(steps)
}

/// The script's command at `t` s, and whether it has ended.
pub fn script_at(steps: &[ScriptStep], t: f64) -> ([f64; 3], bool) {
    match steps.iter().rev().find(|s| s.at_s <= t) {
        Some(s) => (s.xi, s.end),
        None => ([0.0; 3], false),
    }
}

/// What a key does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KeyAction {
    /// Set the twist.
    Set([f64; 3]),
    /// Scale the speeds by this factor.
    Scale(f64),
    /// End the drive.
    End,
    /// Nothing.
    None,
}

/// The keyboard layout: w/s (or ↑/↓) forward/back, a/d (or ←/→) left/right, q/e turn left/right,
/// space stop, +/− faster/slower, x or Esc end. `speed` m/s and `turn` rad/s at full keys.
pub fn key_action(key: char, current: [f64; 3], speed: f64, turn: f64) -> KeyAction {
    let [vx, vy, w] = current;
    match key {
        'w' | '↑' => KeyAction::Set([speed, vy, w]),
        's' | '↓' => KeyAction::Set([-speed, vy, w]),
        'a' | '←' => KeyAction::Set([vx, speed, w]),
        'd' | '→' => KeyAction::Set([vx, -speed, w]),
        'q' => KeyAction::Set([vx, vy, turn]),
        'e' => KeyAction::Set([vx, vy, -turn]),
        ' ' => KeyAction::Set([0.0; 3]),
        '+' => KeyAction::Scale(1.25),
        '-' => KeyAction::Scale(0.8),
        'x' | '\u{1b}' => KeyAction::End,
        _ => KeyAction::None,
    }
}

/// Where operator inputs come from.
pub enum Source {
    /// The terminal keyboard.
    Keyboard,
    /// A script.
    Script(Vec<ScriptStep>),
    /// The first gamepad.
    #[cfg(feature = "gamepad")]
    Gamepad(Box<gilrs::Gilrs>),
}

/// Options of `mprd-host teleop`.
#[derive(Debug, Clone, clap::Args)]
pub struct TeleopArgs {
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// Play a script of timed twists (lines `T VX VY W` or `T end`) instead of the keyboard.
    #[arg(long)]
    pub script: Option<std::path::PathBuf>,
    /// Read the first gamepad (left stick: ẋ, ẏ; right stick: θ̇; South button: stop; Start: end).
    #[cfg(feature = "gamepad")]
    #[arg(long, conflicts_with = "script")]
    pub gamepad: bool,
    /// Inputs per second sent to the master.
    #[arg(long, default_value_t = 20.0)]
    pub rate_hz: f64,
    /// Speed (m/s) of a key press or a full stick.
    #[arg(long, default_value_t = 0.2)]
    pub speed: f64,
    /// Turn rate (rad/s) of a key press or a full stick.
    #[arg(long, default_value_t = 0.4)]
    pub turn: f64,
    /// Take the teleop lease from the operator who holds it (they are told at once; the master
    /// records both names). Without it, this operator's inputs are refused while another holds it.
    #[arg(long)]
    pub take_over: bool,
}

/// What the teleop lease, as the master last published it, means for operator session `me`.
#[derive(Debug, Clone, PartialEq)]
pub enum LeaseView {
    /// `me` holds it.
    Holding,
    /// Nothing says otherwise (not yet heard, or free).
    Open,
    /// `by` took it over from `me`.
    TakenOver {
        /// The new holder.
        by: LeaseHolder,
    },
    /// `me`'s input was refused: `holder` holds it.
    Refused {
        /// The holder.
        holder: Option<LeaseHolder>,
    },
}

/// How `lease` looks to `me`.
pub fn lease_view(lease: Option<&TeleopLease>, me: &LeaseHolder) -> LeaseView {
    let Some(lease) = lease else { return LeaseView::Open };
    match &lease.change {
        LeaseChange::TakenOver { from } if from == me => LeaseView::TakenOver {
            by: lease.holder.clone().unwrap_or(LeaseHolder { operator: "?".into(), session: 0 }),
        },
        LeaseChange::Refused { by } if by == me => LeaseView::Refused { holder: lease.holder.clone() },
        _ if lease.holder.as_ref() == Some(me) => LeaseView::Holding,
        _ => LeaseView::Open,
    }
}

/// Restores the terminal when dropped.
struct RawMode;

impl RawMode {
    fn enter() -> Result<RawMode> {
        crossterm::terminal::enable_raw_mode().context("cannot switch the terminal to raw mode")?;
        Ok(RawMode)
    }
}

impl Drop for RawMode {
    fn drop(&mut self) {
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

/// The next key pressed within `wait`, as the characters of [`key_action`].
fn next_key(wait: Duration) -> Result<Option<char>> {
    use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
    if !event::poll(wait)? {
        return Ok(None);
    }
    Ok(match event::read()? {
        Event::Key(k) if k.kind != KeyEventKind::Release => match k.code {
            KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => Some('x'),
            KeyCode::Char(c) => Some(c.to_ascii_lowercase()),
            KeyCode::Up => Some('↑'),
            KeyCode::Down => Some('↓'),
            KeyCode::Left => Some('←'),
            KeyCode::Right => Some('→'),
            KeyCode::Esc => Some('\u{1b}'),
            _ => None,
        },
        _ => None,
    })
}

#[cfg(feature = "gamepad")]
fn gamepad_input(g: &mut gilrs::Gilrs, speed: f64, turn: f64) -> ([f64; 3], bool) {
    use gilrs::{Axis, Button};
    while g.next_event().is_some() {}
    let Some((_, pad)) = g.gamepads().next() else { return ([0.0; 3], false) };
    let dead = |v: f32| if v.abs() < 0.08 { 0.0 } else { v as f64 };
    if pad.is_pressed(Button::Start) {
        return ([0.0; 3], true);
    }
    if pad.is_pressed(Button::South) {
        return ([0.0; 3], false);
    }
    let vx = dead(pad.value(Axis::LeftStickY)) * speed;
    let vy = -dead(pad.value(Axis::LeftStickX)) * speed;
    let w = -dead(pad.value(Axis::RightStickX)) * turn;
    ([vx, vy, w], false)
}

/// How long teleop waits for the fleet to drive.
const TELEOP_WAIT: Duration = Duration::from_secs(30);

/// Runs a teleoperated drive until the operator (or the script) ends it and the formation stops.
pub async fn teleop(args: &TeleopArgs) -> Result<()> {
    if !(args.rate_hz.is_finite() && (1.0..=200.0).contains(&args.rate_hz)) {
        bail!("--rate-hz {} must be within 1 … 200", args.rate_hz);
    }
    if !(args.speed.is_finite() && args.speed > 0.0 && args.turn.is_finite() && args.turn > 0.0) {
        bail!("--speed and --turn must be positive");
    }
    let mut source = match &args.script {
        Some(p) => {
            let text = mprd_node::files::read_text(p).map_err(|e| anyhow!(e))?;
            Source::Script(parse_script(&text, &p.display().to_string())?)
        }
        #[cfg(feature = "gamepad")]
        None if args.gamepad => {
            Source::Gamepad(Box::new(gilrs::Gilrs::new().map_err(|e| anyhow!("cannot open the gamepads: {e}"))?))
        }
        None => Source::Keyboard,
    };
    let operator = args.fleet.operator()?;
    let s = args.fleet.open().await?;
    // The master's word on the lease: kept by the callback, read by the loop.
    let lease: std::sync::Arc<std::sync::Mutex<Option<TeleopLease>>> = Default::default();
    let heard = lease.clone();
    let lease_key = keys::teleop_lease(&args.fleet.fleet);
    // This operator session's id: sequence numbers count within it, so a restarted teleop (or
    // another operator) is not shut out by an old session's numbers.
    let session_id = operator_session_id();
    let me = LeaseHolder { operator: operator.clone(), session: session_id };
    let mine = me.clone();
    let _lease_sub = s
        .declare_subscriber(lease_key.clone())
        .callback(move |sample| {
            if let Ok(l) = wire::decode::<TeleopLease>(&sample.payload().to_bytes(), &lease_key) {
                if let Ok(mut h) = heard.lock() {
                    // A take-over stays news: the refusals of this session's inputs that were
                    // already on their way must not hide it.
                    if !matches!(lease_view(h.as_ref(), &mine), LeaseView::TakenOver { .. }) {
                        *h = Some(l);
                    }
                }
            }
        })
        .await
        .map_err(|e| anyhow!("cannot subscribe to the teleop lease: {e}"))?;
    let publisher = s
        .declare_publisher(keys::teleop(&args.fleet.fleet, &operator))
        .encoding(wire::encoding::<TeleopCommand>())
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow!("cannot publish teleop inputs: {e}"))?;
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    // Inputs count from the instant the formation rolls (start is time-triggered, after align).
    let waited = Instant::now();
    let mut told: Option<Option<NodeState>> = None;
    loop {
        let state = master_state(&s, &args.fleet.fleet).await;
        if state != Some(NodeState::Driving) && told != Some(state) {
            // Say what it waits for at once, and again whenever that changes.
            match state {
                Some(st) => eprintln!(
                    "teleop: fleet '{}' is {}; waiting up to {} s for it to drive (settings with teleop, \
                     then init, reference, align, start)",
                    args.fleet.fleet,
                    st.name(),
                    TELEOP_WAIT.as_secs().saturating_sub(waited.elapsed().as_secs())
                ),
                None => {
                    eprintln!("teleop: the master of fleet '{}' does not answer its status; waiting", args.fleet.fleet)
                }
            }
            told = Some(state);
        }
        match state {
            Some(NodeState::Driving) => break,
            Some(NodeState::Stopped) => bail!("the fleet's drive has already ended"),
            _ if waited.elapsed() > TELEOP_WAIT => {
                bail!("the fleet is not driving (give settings with teleop, init, reference, align, start)")
            }
            _ => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
    let _raw = match source {
        Source::Keyboard => {
            eprintln!("teleop: w/s forward/back, a/d left/right, q/e turn, space stop, +/- speed, x or Esc end");
            Some(RawMode::enter()?)
        }
        _ => None,
    };
    let began = Instant::now();
    let (mut xi, mut scale, mut ended, mut seq) = ([0.0f64; 3], 1.0f64, false, 0u64);
    let mut held = false;
    let mut ended_at: Option<Instant> = None;
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut last_line = String::new();
    loop {
        let tick = Instant::now();
        match &mut source {
            Source::Keyboard => {
                while let Some(key) = next_key(Duration::ZERO)? {
                    match key_action(key, xi, args.speed * scale, args.turn * scale) {
                        KeyAction::Set(v) => xi = v,
                        KeyAction::Scale(f) => {
                            scale = (scale * f).clamp(0.1, 4.0);
                            xi = xi.map(|v| v * f);
                        }
                        KeyAction::End => ended = true,
                        KeyAction::None => {}
                    }
                }
            }
            Source::Script(steps) => {
                let (v, end) = script_at(steps, began.elapsed().as_secs_f64());
                xi = v;
                ended |= end;
            }
            #[cfg(feature = "gamepad")]
            Source::Gamepad(g) => {
                let (v, end) = gamepad_input(g, args.speed * scale, args.turn * scale);
                xi = v;
                ended |= end;
            }
        }
        let view = lease_view(lease.lock().ok().and_then(|l| l.clone()).as_ref(), &me);
        match &view {
            LeaseView::TakenOver { by } => {
                eprintln!();
                bail!(
                    "operator '{}' took the teleop lease over from you (operator '{operator}'): your inputs no \
                     longer drive the formation",
                    by.operator
                );
            }
            LeaseView::Refused { holder: Some(by) } if held => {
                eprintln!();
                bail!(
                    "operator '{}' took the teleop lease over from you (operator '{operator}'): your inputs no \
                     longer drive the formation",
                    by.operator
                );
            }
            LeaseView::Refused { holder } => {
                eprintln!();
                let who =
                    holder.as_ref().map_or("another operator".to_string(), |h| format!("operator '{}'", h.operator));
                bail!(
                    "{who} holds the teleop lease: your inputs (operator '{operator}') are refused. Wait until it \
                     ends, or pass --take-over"
                );
            }
            LeaseView::Holding => held = true,
            LeaseView::Open => {}
        }
        seq += 1;
        let sent_us = mprd_node::clock::true_now_us();
        let input = TeleopCommand {
            session: session_id,
            seq,
            sent_us,
            xi: if ended { [0.0; 3] } else { xi },
            end: ended,
            take_over: args.take_over && view != LeaseView::Holding,
        };
        if let Ok(bytes) = wire::encode(&input) {
            let _ = publisher.put(bytes).await;
        }
        let line = format!(
            "  ξ_m = ({:+.2} m/s, {:+.2} m/s, {:+.2} rad/s){}",
            input.xi[0],
            input.xi[1],
            input.xi[2],
            if ended { "  ending" } else { "" }
        );
        if terminal {
            eprint!("\r{line}   ");
            let _ = std::io::stderr().flush();
        } else if line != last_line {
            // Not a terminal (a log file, a pipe): one line per change, no carriage returns.
            eprintln!("{line}");
        }
        last_line = line;
        if ended {
            let at = *ended_at.get_or_insert(tick);
            // Keep sending the end until the master reports the drive over.
            if at.elapsed() > Duration::from_millis(300) {
                if master_state(&s, &args.fleet.fleet).await == Some(NodeState::Stopped) {
                    break;
                }
                if at.elapsed() > Duration::from_secs(20) {
                    eprintln!();
                    bail!("the formation did not stop within 20 s of the end");
                }
            }
        }
        tokio::time::sleep_until(tokio::time::Instant::from_std(tick + period)).await;
    }
    eprintln!("{}teleop: the drive ended; load it with `mprd-host data`", if terminal { "\r\n" } else { "" });
    let _ = s.close().await;
    Ok(())
}

/// A random id for one operator session (time and process id, mixed).
pub fn operator_session_id() -> u64 {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let mut z = t ^ ((std::process::id() as u64) << 32);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_parse_and_play() {
        let s = parse_script("# forward, turn, end\n0 0.2 0 0\n1.5 0 0 0.3 # turn\n3 end\n", "s.txt").expect("valid");
        assert_eq!(s.len(), 3);
        assert_eq!(script_at(&s, 0.5), ([0.2, 0.0, 0.0], false));
        assert_eq!(script_at(&s, 2.0), ([0.0, 0.0, 0.3], false));
        assert_eq!(script_at(&s, 3.1), ([0.0; 3], true));
        let e = parse_script("0 0.2 0\n1 end\n", "s.txt").unwrap_err().to_string();
        assert!(e.contains("s.txt: line 1"), "{e}");
        let e = parse_script("1 0 0 0\n0 end\n", "s.txt").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("increase"), "{e}");
        let e = parse_script("0 0 0 nan\n1 end\n", "s.txt").unwrap_err().to_string();
        assert!(e.contains("'nan'"), "{e}");
        assert!(parse_script("0 0.1 0 0\n", "s.txt").unwrap_err().to_string().contains("never ends"));
    }

    #[test]
    fn the_lease_tells_an_operator_whether_it_drives() {
        let me = LeaseHolder { operator: "alice".into(), session: 1 };
        let bob = LeaseHolder { operator: "bob".into(), session: 2 };
        let lease = |holder: Option<&LeaseHolder>, change| TeleopLease { holder: holder.cloned(), change };
        assert_eq!(lease_view(None, &me), LeaseView::Open);
        assert_eq!(lease_view(Some(&lease(Some(&me), LeaseChange::Acquired)), &me), LeaseView::Holding);
        assert_eq!(
            lease_view(Some(&lease(Some(&bob), LeaseChange::TakenOver { from: me.clone() })), &me),
            LeaseView::TakenOver { by: bob.clone() }
        );
        assert_eq!(
            lease_view(Some(&lease(Some(&bob), LeaseChange::Refused { by: me.clone() })), &me),
            LeaseView::Refused { holder: Some(bob.clone()) }
        );
        // Someone else refused, or a release: nothing for me.
        let carol = LeaseHolder { operator: "carol".into(), session: 3 };
        assert_eq!(lease_view(Some(&lease(Some(&me), LeaseChange::Refused { by: carol })), &me), LeaseView::Holding);
        assert_eq!(lease_view(Some(&lease(None, LeaseChange::Released { from: bob })), &me), LeaseView::Open);
    }

    #[test]
    fn keys_set_axes_and_end() {
        assert_eq!(key_action('w', [0.0, 0.1, 0.2], 0.3, 0.5), KeyAction::Set([0.3, 0.1, 0.2]));
        assert_eq!(key_action('d', [0.3, 0.0, 0.0], 0.3, 0.5), KeyAction::Set([0.3, -0.3, 0.0]));
        assert_eq!(key_action('e', [0.0; 3], 0.3, 0.5), KeyAction::Set([0.0, 0.0, -0.5]));
        assert_eq!(key_action(' ', [0.3, 0.3, 0.3], 0.3, 0.5), KeyAction::Set([0.0; 3]));
        assert_eq!(key_action('\u{1b}', [0.0; 3], 0.3, 0.5), KeyAction::End);
        assert_eq!(key_action('z', [0.0; 3], 0.3, 0.5), KeyAction::None);
    }
}
