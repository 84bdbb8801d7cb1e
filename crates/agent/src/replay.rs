//! Replay: uniform sequences from per-world streams of steps, with is_first / is_last /
//! is_terminal and the rewards of every task, bounded in capacity, and written to disk in
//! chunks beside the checkpoint so that a restart loses nothing.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use indrive_world::env::VECTOR;
use rand::Rng;

use crate::config::TerminalPlace;

/// One environment step as stored: the observation, the action that led to it, the
/// rewards of every task received on arriving, and the flags.
#[derive(Debug, Clone, PartialEq)]
pub struct Stored {
    pub image: Vec<u8>,
    pub vector: [f32; VECTOR],
    pub action: [f32; 2],
    pub rewards: [f32; 3],
    pub first: bool,
    pub last: bool,
    pub terminal: bool,
    /// The episode ended here by an infraction, so `rewards` carry the world's infraction
    /// penalty (a stall ends it without one). `model.penalty_by_continue` takes the
    /// penalty out of the reward head's targets by this flag. Replays written before it
    /// read false.
    pub infraction: bool,
}

impl Stored {
    /// The first step of an episode: no action led to it, no reward came with it.
    pub fn first_of(obs: &indrive_world::env::Observation) -> Self {
        Stored {
            image: obs.bev.clone(),
            vector: obs.vector,
            action: [0.0; 2],
            rewards: [0.0; 3],
            first: true,
            last: false,
            terminal: false,
            infraction: false,
        }
    }
}

/// Version 5: vectors of `VECTOR` values.
const MAGIC: &[u8; 8] = b"IDRPLY05";
/// The older versions and the lengths of their vectors.
const OLDER: [(&[u8; 8], usize); 4] = [
    (b"IDRPLY01", 4),
    (b"IDRPLY02", 9),
    (b"IDRPLY03", 10),
    (b"IDRPLY04", 11),
];
/// Floats per step after the image: vector, action (2), rewards (3).
const FLOATS: usize = VECTOR + 5;
/// Steps per chunk file.
pub const CHUNK: usize = 1024;

struct Stream {
    steps: Vec<Stored>,
    /// Index in `steps` of the first step not yet in a chunk file, and the next chunk number.
    saved: usize,
    next_chunk: u64,
    /// Chunk numbers on disk, oldest first, with their step counts.
    chunks: std::collections::VecDeque<(u64, usize)>,
}

pub struct Replay {
    streams: Vec<Stream>,
    capacity: usize,
    image_len: usize,
    dir: Option<PathBuf>,
    /// What `load` could not keep (a damaged last chunk), one line each.
    dropped: Vec<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {message}")]
    Bad { path: String, message: String },
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

fn write_steps(path: &Path, steps: &[Stored], image_len: usize) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(16 + steps.len() * (image_len + FLOATS * 4 + 1));
    buf.extend_from_slice(MAGIC);
    buf.extend_from_slice(&(steps.len() as u32).to_le_bytes());
    buf.extend_from_slice(&(image_len as u32).to_le_bytes());
    for s in steps {
        buf.extend_from_slice(&s.image);
        for v in s.vector.iter().chain(&s.action).chain(&s.rewards) {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        buf.push(
            s.first as u8
                | (s.last as u8) << 1
                | (s.terminal as u8) << 2
                | (s.infraction as u8) << 3,
        );
    }
    indrive_world::atomic_write(path, &buf)
}

fn read_steps(path: &Path, image_len: usize) -> Result<Vec<Stored>, ReplayError> {
    let bad = |m: &str| ReplayError::Bad {
        path: path.display().to_string(),
        message: m.to_string(),
    };
    let mut buf = Vec::new();
    fs::File::open(path)?.read_to_end(&mut buf)?;
    let older = OLDER.iter().find(|(m, _)| buf.starts_with(&m[..]));
    if let (Some((_, values)), true) = (older, buf.len() >= 16) {
        return Err(bad(&format!(
            "a replay chunk of an older indrive (vectors of {values} values, this one keeps \
             {VECTOR}): its run cannot be resumed by this version; train into a new logdir"
        )));
    }
    if buf.len() < 16 || &buf[..8] != MAGIC {
        return Err(bad("not a replay chunk (bad magic)"));
    }
    let n = u32::from_le_bytes(buf[8..12].try_into().unwrap()) as usize;
    let il = u32::from_le_bytes(buf[12..16].try_into().unwrap()) as usize;
    if il != image_len {
        return Err(bad(&format!(
            "images of {il} bytes, this run uses {image_len}"
        )));
    }
    let rec = il + FLOATS * 4 + 1;
    if buf.len() != 16 + n * rec {
        return Err(bad(&format!(
            "holds {} bytes, {n} steps need {}",
            buf.len(),
            16 + n * rec
        )));
    }
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let b = &buf[16 + k * rec..16 + (k + 1) * rec];
        let f = |i: usize| f32::from_le_bytes(b[il + 4 * i..il + 4 * i + 4].try_into().unwrap());
        let flags = b[rec - 1];
        out.push(Stored {
            image: b[..il].to_vec(),
            vector: std::array::from_fn(f),
            action: [f(VECTOR), f(VECTOR + 1)],
            rewards: [f(VECTOR + 2), f(VECTOR + 3), f(VECTOR + 4)],
            first: flags & 1 != 0,
            last: flags & 2 != 0,
            terminal: flags & 4 != 0,
            infraction: flags & 8 != 0,
        });
    }
    Ok(out)
}

impl Replay {
    /// A replay for `worlds` streams of steps with images of `image_len` bytes, holding at
    /// most `capacity` steps, persisted under `dir` when given.
    pub fn new(
        worlds: usize,
        capacity: usize,
        image_len: usize,
        dir: Option<PathBuf>,
    ) -> Result<Self, ReplayError> {
        if let Some(d) = &dir {
            fs::create_dir_all(d)?;
        }
        let streams = (0..worlds)
            .map(|_| Stream {
                steps: vec![],
                saved: 0,
                next_chunk: 0,
                chunks: Default::default(),
            })
            .collect();
        Ok(Replay {
            streams,
            capacity,
            image_len,
            dir,
            dropped: Vec::new(),
        })
    }

    fn chunk_path(&self, w: usize, k: u64) -> Option<PathBuf> {
        self.dir
            .as_ref()
            .map(|d| d.join(format!("world{w:02}-{k:08}.bin")))
    }

    /// The steps of world `w` after its chunk `k - 1`, as a checkpoint wrote them: the
    /// start of what becomes chunk `k`, and stale once chunk `k` is written.
    fn tail_path(&self, w: usize, k: u64) -> Option<PathBuf> {
        self.dir
            .as_ref()
            .map(|d| d.join(format!("world{w:02}-tail{k:08}.bin")))
    }

    /// What `load` could not keep, one line each (a damaged last chunk of a world).
    pub fn dropped(&self) -> &[String] {
        &self.dropped
    }

    /// For each world, the steps it took (stored steps that begin no episode) and the
    /// episodes it began.
    pub fn counts(&self) -> Vec<(u64, u64)> {
        self.streams
            .iter()
            .map(|s| {
                let first = s.steps.iter().filter(|st| st.first).count() as u64;
                (s.steps.len() as u64 - first, first)
            })
            .collect()
    }

    pub fn len(&self) -> usize {
        self.streams.iter().map(|s| s.steps.len()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends a step of world `w`, writing a chunk when one fills and dropping the
    /// oldest chunk when the capacity is passed.
    pub fn add(&mut self, w: usize, step: Stored) -> Result<(), ReplayError> {
        assert_eq!(step.image.len(), self.image_len, "image size");
        self.streams[w].steps.push(step);
        if self.streams[w].steps.len() - self.streams[w].saved >= CHUNK {
            let k = self.streams[w].next_chunk;
            if let Some(p) = self.chunk_path(w, k) {
                let s = &self.streams[w];
                write_steps(&p, &s.steps[s.saved..s.saved + CHUNK], self.image_len)?;
            }
            // A checkpoint's tail of these steps is now in the chunk.
            if let Some(p) = self.tail_path(w, k).filter(|p| p.exists()) {
                fs::remove_file(p)?;
            }
            let s = &mut self.streams[w];
            s.saved += CHUNK;
            s.chunks.push_back((k, CHUNK));
            s.next_chunk += 1;
        }
        while self.len() > self.capacity {
            // Evict a whole chunk from the longest stream that has one.
            let Some(victim) = (0..self.streams.len())
                .filter(|&i| !self.streams[i].chunks.is_empty())
                .max_by_key(|&i| self.streams[i].steps.len())
            else {
                break;
            };
            let (k, n) = self.streams[victim].chunks.pop_front().unwrap();
            if let Some(p) = self.chunk_path(victim, k) {
                let _ = fs::remove_file(p);
            }
            let s = &mut self.streams[victim];
            s.steps.drain(..n);
            s.saved -= n;
        }
        Ok(())
    }

    /// Writes every stream's unsaved tail (at a checkpoint), then removes the tail it
    /// replaces: a stop at any moment leaves one readable tail or the other.
    pub fn flush(&self) -> Result<(), ReplayError> {
        for (w, s) in self.streams.iter().enumerate() {
            if let Some(p) = self.tail_path(w, s.next_chunk) {
                write_steps(&p, &s.steps[s.saved..], self.image_len)?;
            }
            if s.next_chunk > 0 {
                if let Some(old) = self.tail_path(w, s.next_chunk - 1).filter(|p| p.exists()) {
                    fs::remove_file(old)?;
                }
            }
        }
        Ok(())
    }

    /// Reads back what `add` and `flush` wrote under `dir`. A stop can leave a world's
    /// newest chunk beside the tail of a checkpoint before it: that tail's steps are in
    /// the chunk, and it is skipped. A damaged last chunk of a world (a file cut short) is
    /// dropped, with its tail, and said in `dropped`; a damaged chunk before others is an
    /// error, since dropping it would join steps that did not follow each other.
    pub fn load(
        worlds: usize,
        capacity: usize,
        image_len: usize,
        dir: PathBuf,
    ) -> Result<Self, ReplayError> {
        let mut r = Replay::new(worlds, capacity, image_len, Some(dir.clone()))?;
        let mut names: Vec<String> = fs::read_dir(&dir)?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        let number = |name: &str, from: usize| -> Result<u64, ReplayError> {
            name[from..name.len() - 4]
                .parse()
                .map_err(|_| ReplayError::Bad {
                    path: dir.join(name).display().to_string(),
                    message: "not a chunk name".into(),
                })
        };
        for w in 0..worlds {
            let prefix = format!("world{w:02}-");
            let tail_prefix = format!("world{w:02}-tail");
            let chunks: Vec<&String> = names
                .iter()
                .filter(|n| {
                    n.starts_with(&prefix) && !n.starts_with(&tail_prefix) && n.ends_with(".bin")
                })
                .collect();
            let mut damaged = false;
            for (i, name) in chunks.iter().enumerate() {
                let k = number(name, prefix.len())?;
                let steps = match read_steps(&dir.join(name), image_len) {
                    Ok(steps) => steps,
                    Err(e @ ReplayError::Bad { .. }) if i + 1 == chunks.len() => {
                        r.dropped
                            .push(format!("{e}: dropped, with the steps after it"));
                        damaged = true;
                        break;
                    }
                    Err(e) => return Err(e),
                };
                let s = &mut r.streams[w];
                s.chunks.push_back((k, steps.len()));
                s.steps.extend(steps);
                s.saved = s.steps.len();
                s.next_chunk = k + 1;
            }
            if damaged {
                continue;
            }
            let next = r.streams[w].next_chunk;
            for name in names
                .iter()
                .filter(|n| n.starts_with(&tail_prefix) && n.ends_with(".bin"))
            {
                if number(name, tail_prefix.len())? == next {
                    let steps = read_steps(&dir.join(name), image_len)?;
                    r.streams[w].steps.extend(steps);
                }
            }
        }
        Ok(r)
    }

    /// The same steps with no folder behind them: another run's replay read for sampling,
    /// which nothing here may write to.
    pub fn read_only(mut self) -> Self {
        self.dir = None;
        self
    }

    /// `batch` sequences of `seq` consecutive steps, uniformly over all starting points,
    /// but for a share `terminal_share` of them (rounded to whole sequences): those hold a
    /// terminal step (a crash, leaving the road, a stall), drawn uniformly among the
    /// replay's terminals, at a uniform place in the sequence (`TerminalPlace::Anywhere`)
    /// or ending 0 to `seq - 1` steps before it (`TerminalPlace::Ahead`). An episode ends
    /// in a terminal once in about a hundred steps, and uniform sequences show the continue
    /// head too few of them to learn how likely one is, and the actor too few states before
    /// one; this over-weights them on purpose. (The batch builder marks the first step of
    /// each as first, for a fresh model state.)
    pub fn sample(
        &self,
        batch: usize,
        seq: usize,
        terminal_share: f64,
        terminal_place: TerminalPlace,
        rng: &mut impl Rng,
    ) -> Option<Vec<Vec<&Stored>>> {
        let picks = self.draw(batch, seq, terminal_share, terminal_place, rng)?;
        Some(self.sequences(&picks, seq))
    }

    /// Where `sample`'s sequences start, (stream, step): the first share drawn for a
    /// terminal, the rest uniformly.
    fn draw(
        &self,
        batch: usize,
        seq: usize,
        terminal_share: f64,
        terminal_place: TerminalPlace,
        rng: &mut impl Rng,
    ) -> Option<Vec<(usize, usize)>> {
        let weights: Vec<usize> = self
            .streams
            .iter()
            .map(|s| s.steps.len().saturating_sub(seq - 1))
            .collect();
        let total: usize = weights.iter().sum();
        if total == 0 {
            return None;
        }
        // Every terminal in a stream long enough for a whole sequence: (stream, index).
        let terminals: Vec<(usize, usize)> = if terminal_share > 0.0 {
            self.streams
                .iter()
                .enumerate()
                .filter(|(w, _)| weights[*w] > 0)
                .flat_map(|(w, s)| {
                    s.steps
                        .iter()
                        .enumerate()
                        .filter(|(_, st)| st.terminal)
                        .map(move |(i, _)| (w, i))
                })
                .collect()
        } else {
            vec![]
        };
        let ending = if terminals.is_empty() {
            0
        } else {
            ((batch as f64 * terminal_share).round() as usize).min(batch)
        };
        let mut picks = Vec::with_capacity(batch);
        for k in 0..batch {
            let (w, start) = if k < ending {
                let (w, i) = terminals[rng.gen_range(0..terminals.len())];
                let place = rng.gen_range(0..seq);
                (w, self.start_around(w, i, place, seq, terminal_place))
            } else {
                let mut pick = rng.gen_range(0..total);
                let w = weights.iter().position(|&c| {
                    if pick < c {
                        true
                    } else {
                        pick -= c;
                        false
                    }
                })?;
                (w, pick)
            };
            picks.push((w, start));
        }
        Some(picks)
    }

    /// The sequences of `seq` steps starting at `picks`.
    fn sequences(&self, picks: &[(usize, usize)], seq: usize) -> Vec<Vec<&Stored>> {
        picks
            .iter()
            .map(|&(w, start)| self.streams[w].steps[start..start + seq].iter().collect())
            .collect()
    }

    /// Where a sequence of `seq` drawn for the terminal at step `i` of stream `w` starts,
    /// `place` (< seq) steps from it (`TerminalPlace`), kept inside the stream.
    fn start_around(
        &self,
        w: usize,
        i: usize,
        place: usize,
        seq: usize,
        at: TerminalPlace,
    ) -> usize {
        let last_start = self.streams[w].steps.len() - seq;
        let start = match at {
            // The terminal `place` steps into the sequence.
            TerminalPlace::Anywhere => i.saturating_sub(place),
            // The sequence's last step `place` steps before the terminal.
            TerminalPlace::Ahead => (i + 1).saturating_sub(seq + place),
        };
        start.min(last_start)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use std::io::Write;

    fn step(i: usize, first: bool) -> Stored {
        Stored {
            image: vec![(i % 251) as u8; 6],
            // Every value distinct, so that a field read from the wrong place shows.
            vector: std::array::from_fn(|j| i as f32 + 0.25 * j as f32),
            action: [0.5, -0.5],
            rewards: [1.0, 2.0, 3.0],
            first,
            last: false,
            terminal: i.is_multiple_of(97),
            // Every other terminal an infraction, so that the flag's bit shows in the
            // round trip apart from the terminal's.
            infraction: i.is_multiple_of(194),
        }
    }

    /// Two worlds of 500 steps each (world 1's values from 10,000 on), in memory.
    fn two_worlds_of_500_steps() -> Replay {
        let mut r = Replay::new(2, 10_000, 6, None).unwrap();
        for i in 0..500 {
            r.add(0, step(i, i == 0)).unwrap();
            r.add(1, step(10_000 + i, i == 0)).unwrap();
        }
        r
    }

    #[test]
    fn sequences_stay_within_one_world_in_order() {
        let r = two_worlds_of_500_steps();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let seqs = r
            .sample(32, 16, 0.0, TerminalPlace::Anywhere, &mut rng)
            .unwrap();
        {
            for s in seqs {
                for w in s.windows(2) {
                    assert_eq!(w[1].vector[0], w[0].vector[0] + 1.0);
                }
            }
        }
    }

    #[test]
    fn capacity_evicts_whole_old_chunks() {
        let mut r = Replay::new(1, 2 * CHUNK, 6, None).unwrap();
        for i in 0..3 * CHUNK + 10 {
            r.add(0, step(i, i == 0)).unwrap();
        }
        assert!(r.len() <= 2 * CHUNK);
        // The oldest steps went first.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let min = r
            .sample(200, 4, 0.0, TerminalPlace::Anywhere, &mut rng)
            .unwrap()
            .iter()
            .map(|s| s[0].vector[0])
            .fold(f32::MAX, f32::min);
        assert!(min >= CHUNK as f32);
    }

    #[test]
    fn written_and_read_back_exactly() {
        let dir = std::env::temp_dir().join(format!("indrive-replay-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let mut r = Replay::new(2, 1 << 20, 6, Some(dir.clone())).unwrap();
        for i in 0..CHUNK + 300 {
            r.add(i % 2, step(i, i < 2)).unwrap();
        }
        r.flush().unwrap();
        let back = Replay::load(2, 1 << 20, 6, dir.clone()).unwrap();
        assert_eq!(back.len(), r.len());
        for (a, b) in r.streams.iter().zip(&back.streams) {
            assert_eq!(a.steps, b.steps);
        }
        // Both kinds of end came back: infractions (world 0's) and others (world 1's).
        let ends = |w: usize, infraction: bool| {
            back.streams[w]
                .steps
                .iter()
                .any(|st| st.terminal && st.infraction == infraction)
        };
        assert!(ends(0, true) && ends(1, false));
        // A damaged chunk is named in the error.
        let chunk = dir.join("world00-00000000.bin");
        if chunk.exists() {
            let mut f = fs::OpenOptions::new().append(true).open(&chunk).unwrap();
            f.write_all(b"junk").unwrap();
            let e = Replay::load(2, 1 << 20, 6, dir.clone()).err().unwrap();
            assert!(e.to_string().contains("world00-00000000.bin"), "{e}");
            // So is one an older indrive wrote, with its shorter vectors.
            for (magic, values) in OLDER {
                let values = format!("{values} values");
                let mut old = fs::read(&chunk).unwrap();
                old[..8].copy_from_slice(magic);
                fs::write(&chunk, old).unwrap();
                let e = Replay::load(2, 1 << 20, 6, dir.clone())
                    .err()
                    .unwrap()
                    .to_string();
                assert!(
                    e.contains("world00-00000000.bin")
                        && e.contains("older indrive")
                        && e.contains(&values),
                    "{e}"
                );
            }
        }
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_stop_after_a_chunk_keeps_every_step_once() {
        // A checkpoint's tail, then the chunk it becomes, then a stop before the next
        // checkpoint (no flush): the tail is stale and its steps come back once.
        let dir = std::env::temp_dir().join(format!("indrive-replay-stale-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let mut r = Replay::new(1, 1 << 20, 6, Some(dir.clone())).unwrap();
        for i in 0..100 {
            r.add(0, step(i, i == 0)).unwrap();
        }
        r.flush().unwrap();
        let tail = dir.join("world00-tail00000000.bin");
        let kept = fs::read(&tail).unwrap();
        for i in 100..CHUNK + 10 {
            r.add(0, step(i, false)).unwrap();
        }
        // The chunk took the tail's place; a stop between the two writes leaves both.
        assert!(!tail.exists());
        fs::write(&tail, kept).unwrap();
        let back = Replay::load(1, 1 << 20, 6, dir.clone()).unwrap();
        assert_eq!(
            back.len(),
            CHUNK,
            "the chunk's steps, once; the unflushed 10 lost"
        );
        let firsts: Vec<f32> = back.streams[0].steps.iter().map(|s| s.vector[0]).collect();
        assert_eq!(
            firsts,
            (0..CHUNK)
                .map(|i| step(i, false).vector[0])
                .collect::<Vec<_>>()
        );
        assert!(back.dropped().is_empty());
        // After a checkpoint, the tail of the steps past the chunk comes back too.
        r.flush().unwrap();
        assert!(dir.join("world00-tail00000001.bin").exists() && !tail.exists());
        assert_eq!(
            Replay::load(1, 1 << 20, 6, dir.clone()).unwrap().len(),
            CHUNK + 10
        );
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_damaged_last_chunk_is_dropped_and_said() {
        let dir = std::env::temp_dir().join(format!("indrive-replay-torn-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let mut r = Replay::new(1, 1 << 20, 6, Some(dir.clone())).unwrap();
        for i in 0..2 * CHUNK + 5 {
            r.add(0, step(i, i == 0)).unwrap();
        }
        r.flush().unwrap();
        // The last chunk cut short, as a power cut could leave it.
        let last = dir.join("world00-00000001.bin");
        let bytes = fs::read(&last).unwrap();
        fs::write(&last, &bytes[..bytes.len() / 2]).unwrap();
        let back = Replay::load(1, 1 << 20, 6, dir.clone()).unwrap();
        assert_eq!(back.len(), CHUNK, "the first chunk only");
        assert_eq!(back.dropped().len(), 1);
        assert!(
            back.dropped()[0].contains("world00-00000001.bin"),
            "{:?}",
            back.dropped()
        );
        // The first chunk damaged, with one after it: an error naming it.
        fs::write(&last, &bytes).unwrap();
        let first = dir.join("world00-00000000.bin");
        let b0 = fs::read(&first).unwrap();
        fs::write(&first, &b0[..100]).unwrap();
        let e = Replay::load(1, 1 << 20, 6, dir.clone()).err().unwrap();
        assert!(e.to_string().contains("world00-00000000.bin"), "{e}");
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_terminal_share_puts_terminals_in_that_many_sequences() {
        // Terminals at every 97th step (step()), 500 steps a world: 6 a world.
        let r = two_worlds_of_500_steps();
        let holds = |s: &Vec<&Stored>| s.iter().any(|st| st.terminal);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut uniform, mut places) = (0, std::collections::BTreeSet::new());
        for _ in 0..50 {
            let seqs = r
                .sample(16, 8, 0.25, TerminalPlace::Anywhere, &mut rng)
                .unwrap();
            // The first 4 of 16 hold a terminal, at any place, and stay in order.
            for s in &seqs[..4] {
                assert!(holds(s));
                places.insert(s.iter().position(|st| st.terminal).unwrap());
            }
            for s in &seqs {
                for w in s.windows(2) {
                    assert_eq!(w[1].vector[0], w[0].vector[0] + 1.0);
                }
            }
            uniform += seqs[4..].iter().filter(|s| holds(s)).count();
        }
        assert_eq!(places.len(), 8, "terminals only at places {places:?}");
        // Uniform sequences of 8 hold one of a terminal every 97 steps about 8% of the time.
        let share = uniform as f64 / (50.0 * 12.0);
        assert!(share < 0.2, "{share}");
        // With none, the same as uniform; at 0 no terminal is sought.
        let mut plain = Replay::new(1, 10_000, 6, None).unwrap();
        for i in 1..=200 {
            let mut st = step(i, i == 1);
            st.terminal = false;
            plain.add(0, st).unwrap();
        }
        let starts = |share: f64| -> Vec<f32> {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
            let seqs = plain
                .sample(8, 4, share, TerminalPlace::Anywhere, &mut rng)
                .unwrap();
            seqs.iter().map(|s| s[0].vector[0]).collect()
        };
        assert_eq!(starts(0.5), starts(0.0));
    }

    #[test]
    fn terminals_ahead_end_their_sequences_at_or_before_the_terminal() {
        // Terminals at every 97th step (step()), world 0's first step among them.
        let r = two_worlds_of_500_steps();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut leads = std::collections::BTreeSet::new();
        for _ in 0..50 {
            let seqs = r
                .sample(16, 8, 0.25, TerminalPlace::Ahead, &mut rng)
                .unwrap();
            for s in &seqs[..4] {
                let last = s[7].vector[0] as usize;
                match (0..8).find(|u| (last + u).is_multiple_of(97)) {
                    Some(lead) => {
                        leads.insert(lead);
                    }
                    // A terminal too early for a whole sequence before it: the sequence
                    // starts at the stream's start and holds it.
                    None => assert!(s[0].vector[0] == 0.0 && s[0].terminal),
                }
            }
        }
        // The last step from 0 (the terminal itself) to 7 steps before it.
        assert_eq!(leads.len(), 8, "leads {leads:?}");
    }
}
