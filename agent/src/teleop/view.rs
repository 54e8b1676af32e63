//! The operator's terminal view: one screen, redrawn a few times a second, with who drives the side, its safety
//! state and why, its last command against its limits, `z_t`'s age and the phase belief, and the key map. It is
//! rendered to lines first ([`render`]), so a test checks the fields without a terminal; [`Screen`] draws them.

use std::io::Write;

use falcon_common::msg::{ControlHolder, SideStatus};

/// What the view shows besides the side's own status.
#[derive(Debug, Clone, Default)]
pub struct ViewContext {
    /// "arm" or "base".
    pub side: String,
    /// The operator's input, e.g. `keyboard`.
    pub input: String,
    /// Whether this operator has engaged (asked for the side); the side's status says whether it got it.
    pub engaged: Option<bool>,
    pub estop: bool,
    /// Names and [min, max] of the command's values, in the command's order.
    pub limits: Vec<(String, Option<[f32; 2]>)>,
    /// The task's phase names, for the phase belief.
    pub phases: Vec<String>,
    pub key_map: Vec<String>,
    /// Where the log goes while the view is up.
    pub log_file: Option<String>,
    /// Age of the side's status (None: never heard).
    pub status_age_ms: Option<f32>,
}

/// The screen's lines for `status` (None: the side has not reported yet).
pub fn render(ctx: &ViewContext, status: Option<&SideStatus>) -> Vec<String> {
    let mut lines = vec![format!("FALCON teleop - {} side ({})", ctx.side, ctx.input)];
    let Some(s) = status else {
        lines.push(format!("waiting for the {} side's status (is its agent running?)", ctx.side));
        lines.extend(footer(ctx));
        return lines;
    };
    let engaged = match ctx.engaged {
        Some(true) => "  [you: engaged]",
        Some(false) => "  [you: watching - Tab takes over]",
        None => "",
    };
    lines.push(format!("control: {}{engaged}   switches: {}", s.control.name(), s.switches));
    if ctx.engaged.is_some() && !s.operator_alive && s.control != ControlHolder::Teleop {
        lines.push("  (the side does not see this operator yet)".into());
    }
    let safety = if s.holding { "SAFE-STOP" } else { "running" };
    let estop = if ctx.estop { "  estop sent" } else { "" };
    lines.push(format!("safety: {safety}{estop}"));
    for reason in &s.reasons {
        lines.push(format!("  - {reason}"));
    }
    let source = s.command_source.map_or("-".to_string(), |c| format!("{c:?}"));
    lines.push(format!("command (from {source}):"));
    for (i, value) in s.command.iter().enumerate() {
        let (name, range) = ctx.limits.get(i).cloned().unwrap_or_else(|| (format!("#{i}"), None));
        let range = range.map_or(String::new(), |[lo, hi]| format!("   limits [{lo:+.3}, {hi:+.3}]"));
        lines.push(format!("  {name:>8} {value:+8.3}{range}"));
    }
    match (s.latent_age_ms, s.phase) {
        (Some(age), Some((k, belief))) => {
            let name = ctx.phases.get(k as usize).cloned().unwrap_or_else(|| format!("phase {k}"));
            let progress = s.progress.map_or(String::new(), |p| format!(", progress {p:.2}"));
            lines.push(format!("z_t: {age:.0} ms old; phase {name} ({belief:.2}){progress}"));
        }
        (Some(age), None) => lines.push(format!("z_t: {age:.0} ms old")),
        _ => lines.push("z_t: none received".into()),
    }
    if let Some(age) = ctx.status_age_ms.filter(|a| *a > 1000.0) {
        lines.push(format!("(status {age:.0} ms old: the side may be gone)"));
    }
    lines.extend(footer(ctx));
    lines
}

fn footer(ctx: &ViewContext) -> Vec<String> {
    let mut lines = vec![String::new(), "keys:".to_string()];
    lines.extend(ctx.key_map.iter().map(|k| format!("  {k}")));
    lines.push("  x estop, c release estop, Esc / Ctrl-C quit".into());
    if let Some(log) = &ctx.log_file {
        lines.push(format!("log: {log}"));
    }
    lines
}

/// The terminal the view draws on: the alternate screen, left when dropped.
pub struct Screen {
    out: std::io::Stdout,
}

impl Screen {
    /// None when stdout is not a terminal (the view is then off and logs stay on stderr).
    pub fn open() -> Option<Self> {
        use std::io::IsTerminal;
        let mut out = std::io::stdout();
        if !out.is_terminal() {
            return None;
        }
        crossterm::execute!(out, crossterm::terminal::EnterAlternateScreen, crossterm::cursor::Hide).ok()?;
        Some(Self { out })
    }

    pub fn draw(&mut self, lines: &[String]) -> std::io::Result<()> {
        use crossterm::{cursor, queue, terminal};
        queue!(self.out, cursor::MoveTo(0, 0), terminal::Clear(terminal::ClearType::All))?;
        for (row, line) in lines.iter().enumerate() {
            // Raw mode: no newline translation, so every line is placed explicitly.
            queue!(self.out, cursor::MoveTo(0, row as u16))?;
            write!(self.out, "{line}")?;
        }
        self.out.flush()
    }
}

impl Drop for Screen {
    fn drop(&mut self) {
        let _ = crossterm::execute!(self.out, crossterm::cursor::Show, crossterm::terminal::LeaveAlternateScreen);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use falcon_common::msg::CommandSource;

    fn status() -> SideStatus {
        SideStatus {
            seq: 3,
            stamp_ns: 0,
            control: ControlHolder::Operator,
            holding: true,
            reasons: vec!["z_t stale".into()],
            command: vec![0.5, 0.0, 0.1, 0.0, 0.3],
            command_source: Some(CommandSource::Teleop),
            latent_age_ms: Some(42.0),
            phase: Some((1, 0.8)),
            progress: Some(0.4),
            switches: 2,
            operator_alive: true,
        }
    }

    fn context() -> ViewContext {
        ViewContext {
            side: "base".into(),
            input: "keyboard".into(),
            engaged: Some(true),
            limits: vec![("vx".into(), Some([-0.5, 0.8])), ("vy".into(), Some([-0.4, 0.4]))],
            phases: vec!["navigate".into(), "open".into()],
            key_map: vec!["w/s vx +/-".into()],
            log_file: Some("falcon-teleop-base.log".into()),
            ..ViewContext::default()
        }
    }

    #[test]
    fn the_view_shows_control_safety_command_limits_latent_and_keys() {
        let text = render(&context(), Some(&status())).join("\n");
        for field in [
            "control: operator  [you: engaged]   switches: 2",
            "safety: SAFE-STOP",
            "  - z_t stale",
            "command (from Teleop):",
            "vx   +0.500   limits [-0.500, +0.800]",
            "#4   +0.300",
            "z_t: 42 ms old; phase open (0.80), progress 0.40",
            "w/s vx +/-",
            "Esc / Ctrl-C quit",
            "log: falcon-teleop-base.log",
        ] {
            assert!(text.contains(field), "missing `{field}` in\n{text}");
        }
    }

    #[test]
    fn before_the_side_reports_the_view_says_so() {
        let text = render(&context(), None).join("\n");
        assert!(text.contains("waiting for the base side's status"), "{text}");
        assert!(text.contains("w/s vx +/-"), "{text}");
        let mut s = status();
        s.latent_age_ms = None;
        s.phase = None;
        assert!(render(&context(), Some(&s)).join("\n").contains("z_t: none received"));
    }
}
