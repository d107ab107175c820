//! Mutation fuzzing of every reader of user data: the TOML case reader,
//! the Gmsh reader, the expression parser and the checkpoint reader. Each
//! gets mutated copies of real inputs (bit flips, deletions, duplications,
//! truncations, swapped lines, extreme numbers, keywords of its format),
//! with fixed seeds, so a failure is reproducible from the seed it prints.
//! Every input must be accepted or refused with a message, quickly, and
//! never panic (the Gmsh reader in runs also on 2 ranks, which must agree).
//! `BIOFILM_FUZZ_SECONDS=600 scripts/fuzz` runs each reader
//! for that long instead of the fixed count.

mod common;
use biofilm::expr::Expr;
use biofilm::io::checkpoint::{Fingerprint, NodeRows, Record};
use common::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// Inputs per reader in the test suite.
const INPUTS: u64 = 10_000;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const NUMBERS: [&str; 12] = [
    "-1",
    "0",
    "-0",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "999999999999",
    "18446744073709551616",
    "4294967296",
    "2147483648",
];

/// A long run of two-byte characters: messages that echo input must cut
/// it on a character boundary.
const LONG_WIDE: &str = "ééééééééééééééééééééééééééééééééééééééééééééééééééééééééééééééééééé";

/// One to four mutations of `input`, with `words` of its format.
fn mutate(input: &[u8], rng: &mut Rng, words: &[&str]) -> Vec<u8> {
    let mut v = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = v.len();
        match rng.below(8) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = rng.below(256) as u8;
            }
            2 if n > 0 => {
                let a = rng.below(n);
                let b = (a + 1 + rng.below(16)).min(n);
                v.drain(a..b);
            }
            3 if n > 0 => {
                let a = rng.below(n);
                let b = (a + 1 + rng.below(64)).min(n);
                let chunk = v[a..b].to_vec();
                let at = rng.below(v.len());
                v.splice(at..at, chunk);
            }
            4 => {
                let w = words[rng.below(words.len())].as_bytes();
                let at = rng.below(v.len() + 1);
                v.splice(at..at, w.iter().copied());
            }
            5 if n > 0 => {
                // A run of digits replaced by an extreme number.
                let i = rng.below(n);
                if let Some(s) = (i..n).find(|&k| v[k].is_ascii_digit()) {
                    let e = (s..n).find(|&k| !v[k].is_ascii_digit()).unwrap_or(n);
                    let w = NUMBERS[rng.below(NUMBERS.len())].as_bytes();
                    v.splice(s..e, w.iter().copied());
                }
            }
            6 if n > 0 => v.truncate(rng.below(n)),
            _ => {
                let mut lines: Vec<Vec<u8>> = v.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect();
                if lines.len() > 1 {
                    let (a, b) = (rng.below(lines.len()), rng.below(lines.len()));
                    lines.swap(a, b);
                }
                v = lines.join(&b'\n');
            }
        }
    }
    v
}

/// Feed mutated `seeds` to `reader` until `INPUTS` (or the fuzz time) is
/// spent; every outcome must be Ok or a one-line, non-empty message.
fn fuzz(name: &str, seeds: &[Vec<u8>], words: &[&str], mut reader: impl FnMut(&[u8]) -> Result<(), String>) -> u64 {
    let budget = std::env::var("BIOFILM_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok());
    let start = Instant::now();
    let (mut tried, mut refused) = (0u64, 0u64);
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ name.len() as u64);
    loop {
        let done = match budget {
            Some(s) => start.elapsed().as_secs_f64() >= s,
            None => tried >= INPUTS,
        };
        if done {
            break;
        }
        let seed_state = rng.0;
        let input = mutate(&seeds[rng.below(seeds.len())], &mut rng, words);
        let t0 = Instant::now();
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader(&input)));
        let took = t0.elapsed();
        match outcome {
            Err(_) => panic!(
                "{name}: panic on input {tried} (rng state {seed_state:#x}):\n{}",
                String::from_utf8_lossy(&input)
            ),
            Ok(Err(msg)) => {
                refused += 1;
                let line = biofilm::error::one_line(&msg);
                assert!(
                    !line.is_empty() && line.chars().count() <= biofilm::error::MAX_LINE,
                    "{name}: message `{line}`"
                );
            }
            Ok(Ok(())) => {}
        }
        assert!(took < Duration::from_secs(5), "{name}: input {tried} took {took:?}");
        tried += 1;
    }
    eprintln!(
        "fuzz {name}: {tried} inputs ({refused} refused, {} accepted) in {:.1} s, no crash",
        tried - refused,
        start.elapsed().as_secs_f64()
    );
    tried
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

/// The bytes of each of the committed `cases/` files `names` (fuzz seeds).
fn committed(names: &[&str]) -> Vec<Vec<u8>> {
    names.iter().map(|c| read(&case(c))).collect()
}

#[test]
fn the_case_reader_survives_mutated_cases() {
    let seeds = committed(&[
        "heat-transient-2d.toml",
        "turek-hron-fsi2.toml",
        "finger-deformable.toml",
        "mms-diffusion-3d.toml",
    ]);
    let words = [
        "[[",
        "]]",
        "[mesh]",
        "=",
        "\"",
        "'",
        "inf",
        "nan",
        "1e999",
        "[materials.x]",
        "kind = \"box\"",
        "{",
        "}",
        ",",
        "\n",
        "#",
        "refine = 6",
        LONG_WIDE,
    ];
    let file = case("fuzzed.toml");
    let n = fuzz("case", &seeds, &words, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        biofilm::case::parse(&text, &file, &[]).map(|_| ())
    });
    assert!(n >= INPUTS);
}

#[test]
fn the_mesh_reader_survives_mutated_meshes() {
    let seeds = committed(&[
        "meshes/unit-square.msh",
        "meshes/unit-cube.msh",
        "meshes/distorted-square.msh",
    ]);
    let words = [
        "$Nodes\n",
        "$EndNodes\n",
        "$Elements\n",
        "$Entities\n",
        "$PhysicalNames\n",
        "\n",
        " ",
        "-1 ",
        "nan ",
        "5 ",
        "3 ",
        "1e308 ",
        LONG_WIDE,
    ];
    let n = fuzz("msh", &seeds, &words, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        biofilm::mesh::gmsh::parse(&text, "fuzzed.msh")
            .map(|_| ())
            .map_err(|e| e.0)
    });
    assert!(n >= INPUTS);
}

#[test]
fn the_expression_parser_survives_mutated_expressions() {
    let seeds: Vec<Vec<u8>> = [
        "(-1 + 2*D*pi^2 + k)*exp(-t)*sin(pi*x)*sin(pi*y) + k*x",
        "4*1.5*y*(0.41-y)/0.41^2*0.5*(1-cos(pi*t/2))",
        "max(x, y) - min(sqrt(abs(x)), log(1+y^2))",
        "tanh(x*y)^3 / (1e-3 + z)",
    ]
    .iter()
    .map(|s| s.as_bytes().to_vec())
    .collect();
    let words = [
        "(", ")", "^", "-", "+", "sin(", "max(", ",", "x", "1e308", "/0", "e", "pi", "--", "((((", "D", "k", LONG_WIDE,
    ];
    let mut constants = BTreeMap::new();
    constants.insert("D".to_string(), 0.1);
    constants.insert("k".to_string(), 0.5);
    let n = fuzz("expression", &seeds, &words, |bytes| {
        let text = String::from_utf8_lossy(bytes);
        let e = Expr::parse(&text, &constants)?;
        let _ = e.eval(&[0.3, 0.7, 0.1], 0.25);
        let _ = e.derivative(0).map(|d| d.eval(&[0.3, 0.7], 0.25));
        Ok(())
    });
    assert!(n >= INPUTS);
}

/// A checkpoint like the runs write, with every kind of entry.
fn sample_checkpoint(path: &Path) {
    let mut r = Record::new(
        "transport",
        Fingerprint {
            case: "materials.domain.diffusivity = 0.1\ntime.dt = 0.01".into(),
            mesh: "2D, 25 nodes, 16 cells, digest 0123456789abcdef".into(),
        },
    );
    // Node arrays by rows, each row with its mesh id (here in reverse).
    r.node_rows = Some(NodeRows {
        total: 25,
        at: 0,
        ids: (0..25).rev().collect(),
    });
    r.put_node_rows("phi", 1, (0..25).map(|i| (i as f64 * 0.37).sin()).collect());
    r.put("series", 3, (0..30).map(|i| i as f64 / 7.0).collect());
    r.put_ints("loop/step", vec![10]);
    r.put_ints("loop/ranks", vec![1]);
    r.put_scalar("loop/time", 0.1);
    r.put_text("series/columns", "step,time,u".into());
    r.write_file(path).unwrap();
}

#[test]
fn the_checkpoint_reader_survives_damaged_files() {
    let dir = out_dir("fuzz-checkpoint");
    let original = dir.join("original.h5");
    sample_checkpoint(&original);
    let back = Record::read(&original).expect("the sample reads back");
    let phi = back.reals("phi", 25).expect("the node rows back by mesh id");
    assert_eq!(phi[24], 0.0f64.sin(), "row 0 holds mesh id 24");
    let seeds = vec![read(&original)];
    let words = ["\0", "\u{ff}", "HDF", "biofilm-sealed-hdf5 1 0\n"];
    let damaged = dir.join("damaged.h5");
    // As they come: the seal refuses every change before HDF5 parses it.
    let n = fuzz("checkpoint", &seeds, &words, |bytes| {
        std::fs::write(&damaged, bytes).unwrap();
        match Record::read(&damaged) {
            Ok(_) if bytes == seeds[0].as_slice() => Ok(()),
            Ok(_) => panic!("a changed file was read as a checkpoint"),
            Err(e) => Err(e),
        }
    });
    assert!(n >= INPUTS);
}

#[test]
fn the_checkpoint_reader_survives_damaged_contents_behind_a_valid_seal() {
    // Resealed after the damage (as if written so): HDF5 itself and the
    // record's checks meet the damaged contents.
    let dir = out_dir("fuzz-checkpoint-sealed");
    let original = dir.join("original.h5");
    sample_checkpoint(&original);
    let seeds = [read(&original)];
    let damaged = dir.join("damaged.h5");
    let budget = std::env::var("BIOFILM_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok());
    let mut rng = Rng(7);
    let start = Instant::now();
    let mut refused = 0;
    let mut i = 0u64;
    while match budget {
        Some(s) => start.elapsed().as_secs_f64() < s,
        None => i < 2_000,
    } {
        i += 1;
        let mut bytes = mutate(&seeds[0], &mut rng, &["\0", "\u{ff}"]);
        if bytes.len() < biofilm::io::hdf5::USER_BLOCK {
            bytes.resize(biofilm::io::hdf5::USER_BLOCK, 0);
        }
        std::fs::write(&damaged, &bytes).unwrap();
        biofilm::io::hdf5::seal(&damaged).unwrap();
        let outcome = std::panic::catch_unwind(|| Record::read(&damaged));
        match outcome {
            Err(_) => panic!("checkpoint contents: panic on input {i}"),
            Ok(Err(_)) => refused += 1,
            Ok(Ok(_)) => {}
        }
    }
    eprintln!(
        "fuzz sealed checkpoint contents: {i} inputs ({refused} refused) in {:.1} s, no crash",
        start.elapsed().as_secs_f64()
    );
}

/// The reader of a Gmsh file in runs, on 2 ranks: every rank mutates the
/// same way (same seed), rank 0 writes the file, both read their runs.
/// Every input is accepted or refused on both ranks with the same message,
/// and nothing panics or hangs (the outer test bounds the time).
#[test]
#[ignore = "runs under mpirun (the_runs_reader_survives_mutated_meshes_on_two_ranks)"]
fn inner_the_runs_reader_survives_mutated_meshes() {
    use mpi::traits::*;
    let universe = mpi::initialize().expect("MPI");
    let world = universe.world();
    let seeds = committed(&["meshes/unit-square.msh", "meshes/unit-cube.msh"]);
    let words = [
        "$Nodes\n",
        "$Elements\n",
        "$EndNodes\n",
        "\n",
        " ",
        "-1 ",
        "nan ",
        "5 ",
        "1e308 ",
    ];
    let dir = out_dir("fuzz-runs");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("fuzzed.msh");
    let mut rng = Rng(0x5eed_0f2a);
    let (mut tried, mut refused) = (0, 0);
    while tried < 400 {
        let input = mutate(&seeds[rng.below(seeds.len())], &mut rng, &words);
        if world.rank() == 0 {
            std::fs::write(&path, &input).unwrap();
        }
        world.barrier();
        let outcome = biofilm::mesh::gmsh_runs::read_runs(&path, &world);
        // Both ranks end the same way: compare the messages' lengths.
        let mine = outcome.as_ref().err().map_or(0u64, |e| e.0.len() as u64 + 1);
        let mut both = [0u64; 2];
        world.all_gather_into(&mine, &mut both[..]);
        assert_eq!(both[0], both[1], "input {tried}: the ranks disagree: {outcome:?}");
        refused += usize::from(mine > 0);
        tried += 1;
        world.barrier();
    }
    eprintln!("fuzz msh in runs: {tried} inputs ({refused} refused) on 2 ranks, no crash");
}

#[test]
fn the_runs_reader_survives_mutated_meshes_on_two_ranks() {
    let text = run_inner_on_ranks("inner_the_runs_reader_survives_mutated_meshes", 2, 600);
    eprintln!(
        "{}",
        text.lines()
            .filter(|l| l.contains("fuzz"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}
