//! What the crate's candle custom ops share: the signature of their CPU forward and the
//! dispatch of a float kernel on the storage's dtype.

/// The `cpu_fwd` method of a `candle_core::CustomOp2` or `CustomOp3` implementation, its
/// signature written once. `cpu_fwd!(self, (s1, l1), (s2, l2), { .. })` binds the storage
/// (`&CpuStorage`) and layout (`&Layout`) of each input, in order, to the names given; the
/// body returns `Result<(CpuStorage, Shape)>`.
macro_rules! cpu_fwd {
    ($self:ident, $(($s:ident, $l:ident)),+, $body:block) => {
        fn cpu_fwd(
            &$self,
            $($s: &candle_core::CpuStorage, $l: &candle_core::Layout),+
        ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> $body
    };
}

/// The output storage of a kernel generic over the float type: `float_storage!(dtype, "op",
/// |T| body)` evaluates `body` (a `Vec<T>`) with `T` the element type of `dtype` (f32 or f64)
/// and wraps it in the matching `CpuStorage`; another dtype returns the error
/// `"op: unsupported dtype .."` from the enclosing function.
macro_rules! float_storage {
    ($dtype:expr, $op:literal, |$t:ident| $body:expr) => {
        match $dtype {
            candle_core::DType::F32 => {
                type $t = f32;
                candle_core::CpuStorage::F32($body)
            }
            candle_core::DType::F64 => {
                type $t = f64;
                candle_core::CpuStorage::F64($body)
            }
            d => candle_core::bail!("{}: unsupported dtype {:?}", $op, d),
        }
    };
}
