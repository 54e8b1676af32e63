//! Operator input for the teleoperation mode of either agent: a terminal keyboard, a gamepad (feature
//! `gamepad`, through gilrs), or a timed script file (tests and reproducible mixed-autonomy runs).
//!
//! Sources only report events; each side maps them to its own goal (the agents' `teleop` modules).

use std::path::Path;
use std::time::Duration;

/// One operator event.
#[derive(Debug, Clone, PartialEq)]
pub enum TeleopEvent {
    /// A key press (lower-case letter, or ' ' for space).
    Key(char),
    /// A gamepad stick axis, value in [-1, 1].
    Axis(Axis, f32),
    /// Sets a named channel to an absolute value (scripts), e.g. `vx = 0.3`.
    Set(String, f32),
    EStop(bool),
    /// Take the side over from its policy (true) or hand it back (false): `falcon teleop` only.
    Engage(bool),
    /// Tab on the keyboard, North (Y) on a gamepad: take over if not holding the side, else hand back.
    ToggleEngage,
    Quit,
}

pub use falcon_common::msg::Axis;
use falcon_common::msg::OperatorEvent;

impl TeleopEvent {
    /// The event as it crosses the wire to the side's agent; None for the ones the operator's program handles
    /// itself (estop, engagement, quit).
    pub fn to_wire(&self) -> Option<OperatorEvent> {
        match self {
            TeleopEvent::Key(c) => Some(OperatorEvent::Key(*c)),
            TeleopEvent::Axis(a, v) => Some(OperatorEvent::Axis(*a, *v)),
            TeleopEvent::Set(name, v) => Some(OperatorEvent::Set(name.clone(), *v)),
            _ => None,
        }
    }

    pub fn from_wire(event: OperatorEvent) -> Self {
        match event {
            OperatorEvent::Key(c) => TeleopEvent::Key(c),
            OperatorEvent::Axis(a, v) => TeleopEvent::Axis(a, v),
            OperatorEvent::Set(name, v) => TeleopEvent::Set(name, v),
        }
    }
}

/// A source of operator events, polled once per driver tick.
pub trait TeleopInput: Send {
    /// Events since the last poll; `elapsed` is time since the input was started.
    fn poll(&mut self, elapsed: Duration) -> Vec<TeleopEvent>;
    fn describe(&self) -> String;
}

/// A timed script: one `SECONDS name=value [name=value ...]` per line, `#` comments; names are the side's
/// channels, plus `estop=1|0`, `engage=1|0` (take over from the policy / hand back, `falcon teleop`) and
/// `quit=1`. Lines must be in time order.
#[derive(Debug, Clone)]
pub struct ScriptInput {
    steps: Vec<(Duration, Vec<TeleopEvent>)>,
    next: usize,
    name: String,
}

impl ScriptInput {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("teleop script {}: {e}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, name: &str) -> anyhow::Result<Self> {
        let mut steps = Vec::new();
        let mut last = 0.0f64;
        for (n, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let at = |msg: &str| anyhow::anyhow!("teleop script {name} line {}: {msg}", n + 1);
            let mut words = line.split_whitespace();
            let t: f64 = words.next().unwrap_or("").parse().map_err(|_| at("expected a time in seconds first"))?;
            if !(t.is_finite() && t >= last) {
                return Err(at("times must be finite and non-decreasing"));
            }
            last = t;
            let mut events = Vec::new();
            for word in words {
                let (key, value) = word.split_once('=').ok_or_else(|| at(&format!("`{word}` is not name=value")))?;
                let v: f32 = value.parse().map_err(|_| at(&format!("`{value}` is not a number")))?;
                if !v.is_finite() {
                    return Err(at("values must be finite"));
                }
                events.push(match key {
                    "estop" => TeleopEvent::EStop(v != 0.0),
                    "engage" => TeleopEvent::Engage(v != 0.0),
                    "quit" => TeleopEvent::Quit,
                    _ => TeleopEvent::Set(key.to_string(), v),
                });
            }
            // A finite time can still be beyond what a Duration holds (from_secs_f64 would panic).
            let at_time = Duration::try_from_secs_f64(t).map_err(|_| at(&format!("time {t} s is out of range")))?;
            steps.push((at_time, events));
        }
        Ok(Self { steps, next: 0, name: name.to_string() })
    }

    /// Channel names the script sets, so a side can refuse names it does not know before starting.
    pub fn channels(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .steps
            .iter()
            .flat_map(|(_, ev)| ev.iter())
            .filter_map(|e| match e {
                TeleopEvent::Set(k, _) => Some(k.clone()),
                _ => None,
            })
            .collect();
        names.sort();
        names.dedup();
        names
    }

    pub fn finished(&self) -> bool {
        self.next >= self.steps.len()
    }
}

impl TeleopInput for ScriptInput {
    fn poll(&mut self, elapsed: Duration) -> Vec<TeleopEvent> {
        let mut out = Vec::new();
        while self.next < self.steps.len() && self.steps[self.next].0 <= elapsed {
            out.extend(self.steps[self.next].1.iter().cloned());
            self.next += 1;
        }
        out
    }

    fn describe(&self) -> String {
        format!("script {}", self.name)
    }
}

/// Keys from the controlling terminal in raw mode (restored on drop). Esc or Ctrl-C quits, `x` engages estop,
/// `c` releases it, Tab takes the side over or hands it back; every other key goes to the side's key map.
pub struct KeyboardInput {
    _raw: RawModeGuard,
}

struct RawModeGuard;

impl Drop for RawModeGuard {
    fn drop(&mut self) {
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

impl KeyboardInput {
    pub fn open() -> anyhow::Result<Self> {
        use std::io::IsTerminal;
        if !std::io::stdin().is_terminal() {
            anyhow::bail!("keyboard teleop needs a terminal on stdin; use --input script:FILE otherwise");
        }
        crossterm::terminal::enable_raw_mode()?;
        Ok(Self { _raw: RawModeGuard })
    }
}

impl TeleopInput for KeyboardInput {
    fn poll(&mut self, _elapsed: Duration) -> Vec<TeleopEvent> {
        use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
        let mut out = Vec::new();
        while event::poll(Duration::ZERO).unwrap_or(false) {
            let Ok(Event::Key(key)) = event::read() else { continue };
            if key.kind == KeyEventKind::Release {
                continue;
            }
            match key.code {
                KeyCode::Esc => out.push(TeleopEvent::Quit),
                KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => out.push(TeleopEvent::Quit),
                KeyCode::Char('x') => out.push(TeleopEvent::EStop(true)),
                KeyCode::Char('c') => out.push(TeleopEvent::EStop(false)),
                KeyCode::Tab => out.push(TeleopEvent::ToggleEngage),
                KeyCode::Char(ch) => out.push(TeleopEvent::Key(ch.to_ascii_lowercase())),
                _ => {}
            }
        }
        out
    }

    fn describe(&self) -> String {
        "keyboard".into()
    }
}

/// The first connected gamepad, through gilrs. Left stick, right stick and d-pad are reported as axes;
/// South (A) is reported as key ' ', East (B) engages estop, Start releases it, Select quits.
#[cfg(feature = "gamepad")]
pub struct GamepadInput {
    gilrs: gilrs::Gilrs,
}

#[cfg(feature = "gamepad")]
// gilrs holds raw pointers on some platforms; it is only ever used from the driver thread that owns it.
unsafe impl Send for GamepadInput {}

#[cfg(feature = "gamepad")]
impl GamepadInput {
    pub fn open() -> anyhow::Result<Self> {
        let gilrs = gilrs::Gilrs::new().map_err(|e| anyhow::anyhow!("gamepad: {e}"))?;
        if gilrs.gamepads().next().is_none() {
            anyhow::bail!("no gamepad connected");
        }
        Ok(Self { gilrs })
    }
}

#[cfg(feature = "gamepad")]
impl TeleopInput for GamepadInput {
    fn poll(&mut self, _elapsed: Duration) -> Vec<TeleopEvent> {
        use gilrs::{Button, EventType};
        let mut out = Vec::new();
        while let Some(ev) = self.gilrs.next_event() {
            match ev.event {
                EventType::AxisChanged(axis, value, _) => {
                    let a = match axis {
                        gilrs::Axis::LeftStickX => Axis::LeftX,
                        gilrs::Axis::LeftStickY => Axis::LeftY,
                        gilrs::Axis::RightStickX => Axis::RightX,
                        gilrs::Axis::RightStickY => Axis::RightY,
                        gilrs::Axis::DPadX => Axis::DPadX,
                        gilrs::Axis::DPadY => Axis::DPadY,
                        _ => continue,
                    };
                    out.push(TeleopEvent::Axis(a, value.clamp(-1.0, 1.0)));
                }
                EventType::ButtonPressed(Button::South, _) => out.push(TeleopEvent::Key(' ')),
                EventType::ButtonPressed(Button::East, _) => out.push(TeleopEvent::EStop(true)),
                EventType::ButtonPressed(Button::Start, _) => out.push(TeleopEvent::EStop(false)),
                EventType::ButtonPressed(Button::Select, _) => out.push(TeleopEvent::Quit),
                EventType::ButtonPressed(Button::North, _) => out.push(TeleopEvent::ToggleEngage),
                EventType::ButtonPressed(Button::DPadUp, _) => out.push(TeleopEvent::Axis(Axis::DPadY, 1.0)),
                EventType::ButtonPressed(Button::DPadDown, _) => out.push(TeleopEvent::Axis(Axis::DPadY, -1.0)),
                EventType::ButtonPressed(Button::DPadRight, _) => out.push(TeleopEvent::Axis(Axis::DPadX, 1.0)),
                EventType::ButtonPressed(Button::DPadLeft, _) => out.push(TeleopEvent::Axis(Axis::DPadX, -1.0)),
                EventType::ButtonReleased(
                    Button::DPadUp | Button::DPadDown | Button::DPadLeft | Button::DPadRight,
                    _,
                ) => {
                    out.push(TeleopEvent::Axis(Axis::DPadX, 0.0));
                    out.push(TeleopEvent::Axis(Axis::DPadY, 0.0));
                }
                _ => {}
            }
        }
        out
    }

    fn describe(&self) -> String {
        "gamepad".into()
    }
}

/// Opens the input named on the command line: `keyboard`, `gamepad`, or `script:PATH`.
pub fn open_input(spec: &str) -> anyhow::Result<Box<dyn TeleopInput>> {
    if let Some(path) = spec.strip_prefix("script:") {
        return Ok(Box::new(ScriptInput::load(Path::new(path))?));
    }
    match spec {
        "keyboard" => Ok(Box::new(KeyboardInput::open()?)),
        #[cfg(feature = "gamepad")]
        "gamepad" => Ok(Box::new(GamepadInput::open()?)),
        #[cfg(not(feature = "gamepad"))]
        "gamepad" => {
            anyhow::bail!("this build has no gamepad support: rebuild with `--features gamepad` (needs libudev-dev)")
        }
        other => anyhow::bail!("unknown teleop input `{other}`: use keyboard, gamepad or script:PATH"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn script_releases_events_at_their_time() {
        let mut s = ScriptInput::parse("# warm-up\n0.0 vx=0.2\n1.5 vx=0 wz=0.5\n2.0 estop=1\n", "t").unwrap();
        assert_eq!(s.poll(Duration::from_millis(10)), vec![TeleopEvent::Set("vx".into(), 0.2)]);
        assert!(s.poll(Duration::from_millis(1000)).is_empty());
        assert_eq!(s.poll(Duration::from_millis(1600)).len(), 2);
        assert_eq!(s.poll(Duration::from_secs(3)), vec![TeleopEvent::EStop(true)]);
        assert!(s.finished());
        assert_eq!(s.channels(), vec!["vx".to_string(), "wz".to_string()]);
    }

    #[test]
    fn script_errors_name_the_line() {
        let err = ScriptInput::parse("0.0 vx=0.2\n0.5 vx:3\n", "s.txt").unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        assert!(ScriptInput::parse("1.0 vx=1\n0.5 vx=0\n", "s").is_err(), "time going backwards");
    }
}
