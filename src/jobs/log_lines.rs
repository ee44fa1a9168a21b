//! Where a progress bar draws when stderr is not a terminal (a CI log, a Slurm job's output
//! file, `nohup`): indicatif's own stderr target then draws nothing, so an hour-long sweep's log
//! said nothing until it ended. Here each bar becomes a plain text line, written at most once
//! every `every`, plus its last state when the bar goes away, so a batch log shows how far a
//! job is and how fast it goes.

use std::io::Write;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::TermLike;

/// How often a batch log gets a line from one bar.
pub const EVERY: Duration = Duration::from_secs(30);

struct State {
    /// The text indicatif is drawing now (one frame, cursor moves dropped).
    frame: String,
    /// The last frame drawn, not yet written (written at `flush` once `every` has passed).
    pending: Option<String>,
    written: Option<(Instant, String)>,
}

/// An indicatif terminal that writes whole frames as lines to `out`.
pub struct LogLines {
    state: Mutex<State>,
    out: Mutex<Box<dyn Write + Send>>,
    every: Duration,
}

impl LogLines {
    pub fn new(out: Box<dyn Write + Send>, every: Duration) -> Self {
        LogLines { state: Mutex::new(State { frame: String::new(), pending: None, written: None }), out: Mutex::new(out), every }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn emit(&self, line: &str) {
        let mut out = self.out.lock().unwrap_or_else(|p| p.into_inner());
        // A log that cannot be written to loses a progress line, never the job.
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    }
}

impl std::fmt::Debug for LogLines {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogLines").field("every", &self.every).finish()
    }
}

impl TermLike for LogLines {
    fn width(&self) -> u16 {
        120
    }

    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }

    fn write_line(&self, s: &str) -> std::io::Result<()> {
        let s = s.trim();
        if s.is_empty() {
            return Ok(());
        }
        let mut st = self.state();
        if !st.frame.is_empty() {
            st.frame.push(' ');
        }
        st.frame.push_str(s);
        Ok(())
    }

    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.write_line(s)
    }

    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }

    /// The end of a frame: written now if the last line is `every` old (or there was none).
    fn flush(&self) -> std::io::Result<()> {
        let now = Instant::now();
        let line = {
            let mut st = self.state();
            let frame = std::mem::take(&mut st.frame);
            if frame.is_empty() {
                return Ok(());
            }
            let due = st.written.as_ref().is_none_or(|(t, _)| now.duration_since(*t) >= self.every);
            if !due {
                st.pending = Some(frame);
                return Ok(());
            }
            st.pending = None;
            st.written = Some((now, frame.clone()));
            frame
        };
        self.emit(&line);
        Ok(())
    }
}

impl Drop for LogLines {
    /// The bar's last state (its finished count), unless that exact line was the last written.
    fn drop(&mut self) {
        let st = self.state.get_mut().unwrap_or_else(|p| p.into_inner());
        let last = st.pending.take().filter(|p| st.written.as_ref().is_none_or(|(_, w)| w != p));
        if let Some(line) = last {
            self.emit(&line);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// A writer the test can read back.
    #[derive(Clone, Default)]
    struct Shared(Arc<Mutex<Vec<u8>>>);

    impl Write for Shared {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn lines(s: &Shared) -> Vec<String> {
        String::from_utf8(s.0.lock().unwrap().clone()).unwrap().lines().map(str::to_string).collect()
    }

    fn frame(t: &LogLines, s: &str) {
        t.clear_line().unwrap();
        t.write_str(s).unwrap();
        t.flush().unwrap();
    }

    #[test]
    fn frames_are_lines_at_most_every_interval_and_the_last_state_is_kept() {
        let out = Shared::default();
        let t = LogLines::new(Box::new(out.clone()), Duration::from_millis(200));
        frame(&t, "episodes [>   ] 1/4");
        frame(&t, "episodes [=>  ] 2/4");
        assert_eq!(lines(&out), ["episodes [>   ] 1/4"], "the second frame came inside the interval");
        std::thread::sleep(Duration::from_millis(250));
        frame(&t, "episodes [==> ] 3/4");
        frame(&t, "episodes [====] 4/4");
        drop(t);
        assert_eq!(lines(&out), ["episodes [>   ] 1/4", "episodes [==> ] 3/4", "episodes [====] 4/4"]);
    }

    #[test]
    fn a_finished_bar_already_written_is_not_repeated_and_multi_line_frames_join() {
        let out = Shared::default();
        let t = LogLines::new(Box::new(out.clone()), Duration::ZERO);
        t.move_cursor_up(1).unwrap();
        t.write_line("sweep: cells 3/9").unwrap();
        t.write_str("[==  ] 30/90  ").unwrap();
        t.flush().unwrap();
        t.flush().unwrap();
        drop(t);
        assert_eq!(lines(&out), ["sweep: cells 3/9 [==  ] 30/90"]);
    }

    #[test]
    fn a_bar_drawing_to_it_logs_its_progress() {
        let out = Shared::default();
        let target = indicatif::ProgressDrawTarget::term_like(Box::new(LogLines::new(Box::new(out.clone()), Duration::from_secs(3600))));
        let bar = indicatif::ProgressBar::with_draw_target(Some(3), target).with_style(indicatif::ProgressStyle::with_template("{msg} {pos}/{len}").unwrap()).with_message("demos");
        for _ in 0..3 {
            bar.inc(1);
        }
        bar.finish();
        drop(bar);
        let l = lines(&out);
        assert!(!l.is_empty() && l.len() <= 2, "{l:?}");
        assert_eq!(l.last().map(String::as_str), Some("demos 3/3"), "{l:?}");
    }
}
