//! Reading the constants the WGSL shaders repeat, so tests can hold them equal to the Rust
//! constants they mirror (one source of truth: the Rust definition; the shader must agree,
//! checked on every build of the tests). The splatting shaders' constants are checked in
//! `render::project`, the plugin's pass sizes in `plugin::render`, the MPM kernels' in
//! `sim::gpu::tests`, the MLP's in `dynamics::gpu`.
//!
//! Left out on purpose: the WGSL Jacobi SVD's sweep count and tolerances, which are tuned for
//! its f32 arithmetic and differ from the CPU SVD's f64 ones (`svd`; the kernel test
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

    #[test]
    fn the_parser_reads_scalars_hex_and_arrays_and_misses_absent_names() {
        let src = "const A: f32 = -1.0e30;\nconst AB: u32 = 0xffu;\n  const C = array<f32, 2>(1.5, -2.0);\n";
        assert_eq!(wgsl_constant(src, "A"), Some(vec![-1.0e30]));
        assert_eq!(wgsl_constant(src, "AB"), Some(vec![255.0]));
        assert_eq!(wgsl_constant(src, "C"), Some(vec![1.5, -2.0]));
        assert_eq!(wgsl_constant(src, "D"), None);
    }
}
