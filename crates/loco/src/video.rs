//! Videos of runs: an animated GIF written in-process, or MP4 through `ffmpeg` where it is on
//! PATH (raw RGB frames piped into it; an H.264 encoder is far more than this crate should
//! carry).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

use crate::LocoError;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VideoFormat {
    Gif,
    Mp4,
}

impl VideoFormat {
    /// `gif` or `mp4`, as `--format` takes it.
    pub fn named(name: &str) -> Result<Self, LocoError> {
        match name.to_ascii_lowercase().as_str() {
            "gif" => Ok(Self::Gif),
            "mp4" => Ok(Self::Mp4),
            _ => Err(LocoError::Invalid(format!("unknown video format '{name}': expected gif or mp4"))),
        }
    }

    /// The format `format` names, else the one `path`'s extension names.
    pub fn choose(format: Option<&str>, path: &Path) -> Result<Self, LocoError> {
        match format {
            Some(name) => Self::named(name),
            None => match path.extension().and_then(|e| e.to_str()) {
                Some(ext) => Self::named(ext).map_err(|_| {
                    LocoError::Invalid(format!("{} ends in neither .gif nor .mp4; name the format", path.display()))
                }),
                None => Err(LocoError::Invalid(format!("{} has no .gif or .mp4 extension", path.display()))),
            },
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            Self::Gif => "gif",
            Self::Mp4 => "mp4",
        }
    }
}

/// Size and rate of a video.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VideoOptions {
    pub format: VideoFormat,
    pub width: u32,
    pub height: u32,
    pub frames_per_second: usize,
}

impl VideoOptions {
    /// Refuses sizes no encoder takes: empty frames, frames a GIF cannot hold (65535 pixels a
    /// side), odd sides for MP4 (its 4:2:0 colour halves both), rates outside 1–50 (the policy's
    /// rate is the fastest anything moves).
    pub fn check(&self) -> Result<(), LocoError> {
        let invalid = |why: String| Err(LocoError::Invalid(why));
        if self.width < 16 || self.height < 16 || self.width > 4096 || self.height > 4096 {
            return invalid(format!("video size {}x{}: each side must be 16 to 4096 pixels", self.width, self.height));
        }
        if self.format == VideoFormat::Mp4 && (self.width % 2 == 1 || self.height % 2 == 1) {
            return invalid(format!("MP4 needs even sides, got {}x{}", self.width, self.height));
        }
        if !(1..=50).contains(&self.frames_per_second) {
            return invalid(format!("{} frames per second: expected 1 to 50", self.frames_per_second));
        }
        Ok(())
    }
}

/// A video written frame by frame (RGB, rows top to bottom).
pub enum VideoWriter {
    Gif(GifWriter),
    Mp4(Mp4Writer),
}

impl VideoWriter {
    pub fn create(path: &Path, options: &VideoOptions) -> Result<Self, LocoError> {
        options.check()?;
        let (w, h, fps) = (options.width, options.height, options.frames_per_second);
        Ok(match options.format {
            VideoFormat::Gif => Self::Gif(GifWriter::create(path, w, h, fps)?),
            VideoFormat::Mp4 => Self::Mp4(Mp4Writer::create(path, w, h, fps)?),
        })
    }

    pub fn frame(&mut self, rgb: &[u8]) -> Result<(), LocoError> {
        match self {
            Self::Gif(gif) => gif.frame(rgb),
            Self::Mp4(mp4) => mp4.frame(rgb),
        }
    }

    /// Completes the file (for MP4: waits for ffmpeg and reports its failure).
    pub fn finish(self) -> Result<(), LocoError> {
        match self {
            Self::Gif(gif) => {
                drop(gif);
                Ok(())
            }
            Self::Mp4(mp4) => mp4.finish(),
        }
    }
}

/// An animated GIF written frame by frame (RGB, rows top to bottom), looping.
pub struct GifWriter {
    encoder: gif::Encoder<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    width: u16,
    height: u16,
    delay: u16,
}

impl GifWriter {
    pub fn create(path: &Path, width: u32, height: u32, frames_per_second: usize) -> Result<Self, LocoError> {
        let err = |e: &dyn std::fmt::Display| LocoError::Io(path.display().to_string(), e.to_string());
        let file = std::fs::File::create(path).map_err(|e| err(&e))?;
        let mut encoder =
            gif::Encoder::new(std::io::BufWriter::new(file), width as u16, height as u16, &[]).map_err(|e| err(&e))?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(|e| err(&e))?;
        let delay = (100 / frames_per_second.max(1)) as u16;
        Ok(Self { encoder, path: path.to_path_buf(), width: width as u16, height: height as u16, delay })
    }

    pub fn frame(&mut self, rgb: &[u8]) -> Result<(), LocoError> {
        let mut frame = gif::Frame::from_rgb_speed(self.width, self.height, rgb, 10);
        frame.delay = self.delay;
        self.encoder.write_frame(&frame).map_err(|e| LocoError::Io(self.path.display().to_string(), e.to_string()))
    }
}

const FFMPEG: &str = "ffmpeg";

/// ffmpeg's arguments for raw RGB frames of `width` × `height` on standard input, encoded as
/// H.264 in 4:2:0 (what browsers and players take) into `path`.
pub fn ffmpeg_args(path: &Path, width: u32, height: u32, frames_per_second: usize) -> Vec<String> {
    let mut args: Vec<String> = ["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.extend(["-s".into(), format!("{width}x{height}"), "-r".into(), frames_per_second.to_string()]);
    args.extend(
        ["-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-movflags", "+faststart"].map(String::from),
    );
    args.push(path.display().to_string());
    args
}

/// An MP4 encoded by an `ffmpeg` child process fed raw frames.
pub struct Mp4Writer {
    child: Child,
    stdin: Option<ChildStdin>,
    path: PathBuf,
    frame_bytes: usize,
}

impl Mp4Writer {
    pub fn create(path: &Path, width: u32, height: u32, frames_per_second: usize) -> Result<Self, LocoError> {
        let mut child = Command::new(FFMPEG)
            .args(ffmpeg_args(path, width, height, frames_per_second))
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                LocoError::Invalid(if e.kind() == std::io::ErrorKind::NotFound {
                    "writing MP4 needs ffmpeg, which is not on PATH: install it or write a .gif".to_string()
                } else {
                    format!("cannot start {FFMPEG}: {e}")
                })
            })?;
        let stdin = child.stdin.take();
        Ok(Self { child, stdin, path: path.to_path_buf(), frame_bytes: (width * height * 3) as usize })
    }

    pub fn frame(&mut self, rgb: &[u8]) -> Result<(), LocoError> {
        if rgb.len() != self.frame_bytes {
            return Err(LocoError::Invalid(format!("a frame of {} bytes, expected {}", rgb.len(), self.frame_bytes)));
        }
        let stdin = self.stdin.as_mut().expect("the pipe stays open until finish");
        match stdin.write_all(rgb) {
            Ok(()) => Ok(()),
            // ffmpeg quit: its own message says why.
            Err(_) => Err(self.failure()),
        }
    }

    pub fn finish(mut self) -> Result<(), LocoError> {
        drop(self.stdin.take());
        let status = self.child.wait().map_err(|e| LocoError::Io(self.path.display().to_string(), e.to_string()))?;
        if status.success() { Ok(()) } else { Err(self.failure()) }
    }

    /// ffmpeg's exit and its last message, after it stopped.
    fn failure(&mut self) -> LocoError {
        drop(self.stdin.take());
        let mut message = String::new();
        if let Some(mut err) = self.child.stderr.take() {
            std::io::Read::read_to_string(&mut err, &mut message).ok();
        }
        let status = self.child.wait().map(|s| s.to_string()).unwrap_or_else(|e| e.to_string());
        let last = message.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("no message");
        LocoError::Io(self.path.display().to_string(), format!("ffmpeg failed ({status}): {last}"))
    }
}

/// A writer dropped without `finish` (an error on the way) still lets ffmpeg end its file
/// rather than leave it running.
impl Drop for Mp4Writer {
    fn drop(&mut self) {
        drop(self.stdin.take());
        self.child.wait().ok();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_format_comes_from_the_flag_or_the_extension() {
        assert_eq!(VideoFormat::choose(None, Path::new("walk.MP4")).unwrap(), VideoFormat::Mp4);
        assert_eq!(VideoFormat::choose(None, Path::new("walk.gif")).unwrap(), VideoFormat::Gif);
        assert_eq!(VideoFormat::choose(Some("mp4"), Path::new("walk.gif")).unwrap(), VideoFormat::Mp4);
        assert!(VideoFormat::choose(None, Path::new("walk.avi")).unwrap_err().to_string().contains("neither"));
        assert!(VideoFormat::named("webm").unwrap_err().to_string().contains("gif or mp4"));
    }

    #[test]
    fn sizes_and_rates_no_encoder_takes_are_refused() {
        let ok = VideoOptions { format: VideoFormat::Mp4, width: 320, height: 240, frames_per_second: 25 };
        assert!(ok.check().is_ok());
        let odd = VideoOptions { width: 321, ..ok };
        assert!(odd.check().unwrap_err().to_string().contains("even"));
        assert!(VideoOptions { format: VideoFormat::Gif, ..odd }.check().is_ok());
        assert!(VideoOptions { frames_per_second: 0, ..ok }.check().is_err());
        assert!(VideoOptions { width: 8, ..ok }.check().is_err());
    }

    #[test]
    fn ffmpeg_reads_raw_rgb_frames_of_the_given_size_and_rate() {
        let args = ffmpeg_args(Path::new("out/walk.mp4"), 320, 240, 25);
        let after = |flag: &str| args[args.iter().position(|a| a == flag).unwrap() + 1].clone();
        assert_eq!(after("-f"), "rawvideo");
        assert_eq!(after("-s"), "320x240");
        assert_eq!(after("-r"), "25");
        assert_eq!(after("-i"), "-");
        assert_eq!(args.iter().filter(|a| *a == "-pix_fmt").count(), 2);
        assert_eq!(args.last().unwrap(), "out/walk.mp4");
    }

    /// With ffmpeg on PATH the file is a real MP4 (its `ftyp` box); without it, the error says
    /// what is missing.
    #[test]
    fn an_mp4_is_written_or_the_missing_ffmpeg_is_named() {
        let dir = std::env::temp_dir().join(format!("quadnav-video-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("test.mp4");
        let options = VideoOptions { format: VideoFormat::Mp4, width: 32, height: 32, frames_per_second: 10 };
        let has_ffmpeg = Command::new(FFMPEG).arg("-version").output().is_ok_and(|o| o.status.success());
        let result = VideoWriter::create(&path, &options).and_then(|mut video| {
            for i in 0..10u8 {
                video.frame(&vec![i * 20; 32 * 32 * 3])?;
            }
            video.finish()
        });
        if has_ffmpeg {
            result.unwrap();
            let bytes = std::fs::read(&path).unwrap();
            assert_eq!(&bytes[4..8], b"ftyp", "not an MP4");
        } else {
            eprintln!("ffmpeg is not installed: checking the error instead of the file");
            let err = result.unwrap_err().to_string();
            assert!(err.contains("needs ffmpeg") && err.contains("not on PATH"), "{err}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
