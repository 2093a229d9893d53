//! The instruction set the step's three hot loops run with, chosen once per engine at run time.
//!
//! The default build targets any x86-64 (SSE2), so that one binary runs on every node of a
//! cluster. Where the processor has AVX2, the loops run as copies compiled for it: the same
//! IEEE operations on the same operands in the same order (Rust never fuses a multiply and an
//! add, and no fused multiply-add is enabled), so the same bits, with the three-operand VEX
//! encodings and wider vectors (+3 % on one thread, +8 % on two on an AMD EPYC 7002; README,
//! "Performance"). A test checks the bits against the baseline loops.

/// Which compiled copy of the hot loops a [`crate::engine::Simulation`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Isa(Level);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Isa {
    /// The loops as built for the binary's target (any x86-64: SSE2).
    pub const BASELINE: Isa = Isa(Level::Baseline);

    /// The best copy this processor runs: AVX2 where it has it, else the baseline.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa(Level::Avx2);
        }
        Isa::BASELINE
    }

    /// Its name, as `study bench` reports it: "avx2" or "baseline".
    pub fn name(self) -> &'static str {
        match self.0 {
            Level::Baseline => "baseline",
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => "avx2",
        }
    }

    /// Runs `kernel` compiled for this instruction set.
    #[inline(always)]
    pub fn run<K: Kernel>(self, kernel: K) -> K::Output {
        match self.0 {
            Level::Baseline => kernel.run(),
            // SAFETY: `Level::Avx2` is only made by `detect`, after the processor said it has
            // AVX2.
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => unsafe { with_avx2(kernel) },
        }
    }
}

/// A loop that [`Isa::run`] compiles once per instruction set. Its `run` must be
/// `#[inline(always)]`, so that its body is compiled inside each copy (a closure would be
/// called, not inlined, and run as baseline code).
pub trait Kernel {
    type Output;
    fn run(self) -> Self::Output;
}

/// `kernel.run()` compiled with AVX2 enabled.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn with_avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}
