//! The constants the WGSL shaders repeat, tested equal to the Rust constants they mirror (one
//! source of truth: the Rust definition; the shader must agree, checked here on every build of
//! the tests). The MPM kernels' constants are checked in `sim::gpu::tests`, the MLP's in
//! `dynamics::gpu`.
//!
//! Left out on purpose: the WGSL Jacobi SVD's sweep count and tolerances, which are tuned for
//! its f32 arithmetic and differ from the CPU SVD's f64 ones (`sim::svd`; the kernel test
//! `the_wgsl_svd_agrees_with_the_cpu_svd` bounds the difference they make).

/// The value(s) of `const NAME ... = VALUE;` in a WGSL source: a scalar (`1.0`, `3u`, `0xffu`,
/// `-1.0e30`) or an `array<T, N>(a, b, …)`. `None` when the constant is absent.
pub(crate) fn wgsl_constant(source: &str, name: &str) -> Option<Vec<f64>> {
    let line = source.lines().map(str::trim).find(|l| {
        l.strip_prefix("const ")
            .and_then(|rest| rest.strip_prefix(name))
            .is_some_and(|rest| rest.starts_with(':') || rest.starts_with(' ') || rest.starts_with('='))
    })?;
    let value = line.split_once('=')?.1.trim().trim_end_matches(';').trim();
    let list = match value.split_once('(') {
        Some((_, args)) => args.trim_end_matches(')').split(',').map(str::trim).collect::<Vec<_>>(),
        None => vec![value],
    };
    list.into_iter().map(parse_number).collect()
}

fn parse_number(text: &str) -> Option<f64> {
    // One type suffix at most; a hex literal's trailing `f` is a digit, not a suffix.
    let unsuffixed = |t: &'_ str, suffixes: &[char]| -> String {
        let mut t = t.to_string();
        if t.ends_with(suffixes) {
            t.pop();
        }
        t
    };
    match text.strip_prefix("0x") {
        Some(hex) => u64::from_str_radix(&unsuffixed(hex, &['u', 'i']), 16).ok().map(|v| v as f64),
        None => unsuffixed(text, &['u', 'i', 'f']).parse().ok(),
    }
}

#[cfg(test)]
mod tests {
    use super::wgsl_constant;

    const PROJECT: &str = include_str!("../shaders/splat_project.wgsl");
    const COMMON: &str = include_str!("../shaders/splat_common.wgsl");

    /// The shader's f32 constant is the Rust one, to the bit.
    fn same_f32(source: &str, name: &str, rust: &[f32]) {
        let wgsl = wgsl_constant(source, name).unwrap_or_else(|| panic!("no const {name} in the shader"));
        let wgsl: Vec<f32> = wgsl.iter().map(|&v| v as f32).collect();
        assert_eq!(wgsl, rust, "{name}: the shader's value differs from the Rust constant");
    }

    #[test]
    fn the_splatting_shaders_use_the_cpu_rasterisers_constants() {
        use crate::render::project::{ALPHA_THRESHOLD, EIGEN_DISCRIMINANT_FLOOR, LOW_PASS_VARIANCE, RADIUS_SIGMAS};
        use crate::splat::sh::{SH_C0, SH_C1, SH_C2, SH_C3};
        same_f32(PROJECT, "LOW_PASS_VARIANCE", &[LOW_PASS_VARIANCE]);
        same_f32(PROJECT, "RADIUS_SIGMAS", &[RADIUS_SIGMAS]);
        same_f32(PROJECT, "EIGEN_DISCRIMINANT_FLOOR", &[EIGEN_DISCRIMINANT_FLOOR]);
        same_f32(PROJECT, "SH_C0", &[SH_C0]);
        same_f32(PROJECT, "SH_C1", &[SH_C1]);
        same_f32(PROJECT, "SH_C2", &SH_C2);
        same_f32(PROJECT, "SH_C3", &SH_C3);
        same_f32(COMMON, "ALPHA_THRESHOLD", &[ALPHA_THRESHOLD]);
        same_f32(COMMON, "MAX_ALPHA", &[crate::render::raster::MAX_ALPHA]);
        same_f32(PROJECT, "F32_MAX", &[f32::MAX]);
    }

    #[cfg(feature = "plugin")]
    #[test]
    fn the_splatting_passes_use_the_plugins_sizes() {
        use crate::plugin::render::shader_sizes::{CULLED_KEY, PROJECT_WORKGROUP, RADIX_BITS_PER_PASS, RADIX_BLOCK};
        let sort = include_str!("../shaders/splat_radix_sort.wgsl");
        let one = |src: &str, name: &str| wgsl_constant(src, name).unwrap_or_else(|| panic!("no const {name}"))[0];
        assert_eq!(one(PROJECT, "CULLED_KEY"), f64::from(CULLED_KEY));
        assert_eq!(one(PROJECT, "WORKGROUP"), f64::from(PROJECT_WORKGROUP));
        assert_eq!(one(sort, "BLOCK"), f64::from(RADIX_BLOCK));
        assert_eq!(one(sort, "DIGITS"), f64::from(1u32 << RADIX_BITS_PER_PASS));
        assert_eq!(one(sort, "DIGIT_MASK"), f64::from((1u32 << RADIX_BITS_PER_PASS) - 1));
    }

    #[test]
    fn the_parser_reads_scalars_hex_and_arrays_and_misses_absent_names() {
        let src = "const A: f32 = -1.0e30;\nconst AB: u32 = 0xffu;\n  const C = array<f32, 2>(1.5, -2.0);\n";
        assert_eq!(wgsl_constant(src, "A"), Some(vec![-1.0e30]));
        assert_eq!(wgsl_constant(src, "AB"), Some(vec![255.0]));
        assert_eq!(wgsl_constant(src, "C"), Some(vec![1.5, -2.0]));
        assert_eq!(wgsl_constant(src, "D"), None);
    }
}
