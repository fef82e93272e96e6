//! `uuv-lab kernels`: which CNN convolution kernel families this CPU can run, and which one
//! this process runs (`UUV_CNN_KERNELS`, else the fastest).

use uuv_inference::engine::{KERNELS_ENV, KernelFamily, process_kernels};

/// Arguments of `uuv-lab kernels`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Every command that runs the CNN (infer, mission, dataset, train, \
    eval; uuv-inference in the runtime) runs the family printed here. Force one with \
    UUV_CNN_KERNELS=avx512|avx2|portable (auto or unset: the fastest this CPU supports); a \
    family the CPU cannot run, or any other value, is an error at start.\n\nExample (what \
    .ci/run does): for f in $(uuv-lab kernels --supported); do UUV_CNN_KERNELS=$f cargo test \
    -p uuv-inference; done")]
pub struct Args {
    /// Print only the names of the families this CPU supports, one per line, slowest first.
    #[arg(long)]
    pub supported: bool,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.supported {
        for f in KernelFamily::supported_families() {
            println!("{f}");
        }
        return Ok(());
    }
    for f in KernelFamily::ALL.iter().rev() {
        let can = if f.supported() { "supported" } else { "not supported" };
        println!("{:<9} needs {:<27} {can}", f.name(), f.needs());
    }
    let s = process_kernels()?;
    println!("this process runs: {s}");
    if std::env::var_os(KERNELS_ENV).is_none() {
        println!("({KERNELS_ENV} is not set)");
    }
    Ok(())
}
