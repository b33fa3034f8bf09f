"""Exact VJP of the VAE encoder as a plain forward graph.

Neither ``torch.func.vjp`` nor ``torch.autograd.grad`` inside a module's forward can be exported
directly (both exporters fail on functorch / fake tensors). What works:

1. ``make_fx`` traces f(frames, cot_mean, cot_logvar) = (mean, logvar, vjp_fn(cot_mean, cot_logvar))
   into a flat aten graph in which the backward ops are ordinary nodes. The weights are frozen,
   so only the gradient of the input is computed.
2. The decomposition table is ``core_aten_decompositions()`` plus three rules for ops the ONNX
   translator lacks:
   - ``convolution_backward`` (grad_input only) -> transposed ``convolution`` (ONNX ConvTranspose)
     with the ``output_padding`` that makes strided convolutions round-trip to the input size;
   - ``avg_pool2d_backward`` -> grouped transposed convolution with a constant 1/(kh*kw) kernel;
   - ``empty_like`` (lowered to ``empty_permuted``, which has no ONNX translation) -> zeros.
3. The traced ``GraphModule`` is exported like any module (dynamo, opset 18); see onnx_io for the
   post-pass that turns constant-folded zero tensors back into ``ConstantOfShape``.

The trace runs in fake-tensor mode, so it costs no compute and no activation memory even at
480x720; the real numbers are checked afterwards against ``torch.autograd.grad``.
"""

from __future__ import annotations

import torch
from torch._decomp import core_aten_decompositions
from torch.fx.experimental.proxy_tensor import make_fx

aten = torch.ops.aten


def _convolution_backward(grad_output, input, weight, bias_sizes, stride, padding, dilation, transposed,
                          output_padding, groups, output_mask):
    if transposed:
        raise NotImplementedError("convolution_backward of a transposed convolution (not used by the encoder)")
    if output_mask[1] or output_mask[2]:
        raise NotImplementedError("convolution_backward: weight/bias gradients requested; freeze the weights")
    spatial = input.dim() - 2
    # Size of a transposed conv: (o-1)*s - 2p + d*(k-1) + 1 + output_padding; pick output_padding
    # so that it equals the forward input size (strided convs drop up to s-1 trailing elements).
    out_pad = []
    for i in range(spatial):
        base = ((grad_output.shape[2 + i] - 1) * stride[i] - 2 * padding[i]
                + dilation[i] * (weight.shape[2 + i] - 1) + 1)
        out_pad.append(input.shape[2 + i] - base)
    grad_input = aten.convolution.default(grad_output, weight, None, stride, padding, dilation, True, out_pad,
                                          groups)
    return grad_input, None, None


def _avg_pool2d_backward(grad_output, input, kernel_size, stride, padding, ceil_mode, count_include_pad,
                         divisor_override):
    kh, kw = kernel_size if len(kernel_size) == 2 else (kernel_size[0], kernel_size[0])
    if not stride:
        stride = (kh, kw)
    sh, sw = stride if len(stride) == 2 else (stride[0], stride[0])
    ph, pw = padding if len(padding) == 2 else (padding[0], padding[0])
    if ceil_mode or divisor_override is not None or ((ph or pw) and not count_include_pad):
        raise NotImplementedError("avg_pool2d_backward: only floor mode with a constant divisor kh*kw")
    batched = grad_output.dim() == 4
    go = grad_output if batched else grad_output.unsqueeze(0)
    inp_shape = input.shape if batched else (1, *input.shape)
    channels = go.shape[1]
    kernel = torch.full((channels, 1, kh, kw), 1.0 / (kh * kw), dtype=go.dtype, device=go.device)
    out_pad = [inp_shape[2] - ((go.shape[2] - 1) * sh - 2 * ph + kh),
               inp_shape[3] - ((go.shape[3] - 1) * sw - 2 * pw + kw)]
    grad_input = aten.convolution.default(go, kernel, None, [sh, sw], [ph, pw], [1, 1], True, out_pad, channels)
    return grad_input if batched else grad_input.squeeze(0)


def _empty_like(x, *, dtype=None, layout=None, device=None, pin_memory=None, memory_format=None):
    return aten.full.default(x.shape, 0.0, dtype=dtype or x.dtype, device=device or x.device)


def decomposition_table() -> dict:
    table = dict(core_aten_decompositions())
    table[aten.convolution_backward.default] = _convolution_backward
    table[aten.avg_pool2d_backward.default] = _avg_pool2d_backward
    table[aten.empty_like.default] = _empty_like
    return table


def trace_encoder_vjp(encoder: torch.nn.Module, frames: torch.Tensor, cot_mean: torch.Tensor,
                      cot_logvar: torch.Tensor, tracing_mode: str = "fake") -> torch.fx.GraphModule:
    """GraphModule (frames, cot_mean, cot_logvar) -> (mean, logvar, grad_frames).

    grad_frames = J_mean^T cot_mean + J_logvar^T cot_logvar for ``encoder`` (whose forward returns
    (mean, logvar), the logvar clamp included) at ``frames``.
    """

    def vjp_of_encoder(frames, cot_mean, cot_logvar):
        (mean, logvar), vjp_fn = torch.func.vjp(encoder, frames)
        (grad_frames,) = vjp_fn((cot_mean, cot_logvar))
        return mean, logvar, grad_frames

    # Distinct tensors: make_fx maps one tensor object passed twice to a single placeholder.
    frames, cot_mean, cot_logvar = (t.detach().clone() for t in (frames, cot_mean, cot_logvar))
    with torch.no_grad():
        gm = make_fx(vjp_of_encoder, decomposition_table=decomposition_table(), tracing_mode=tracing_mode,
                     _allow_non_fake_inputs=True)(
            frames, cot_mean, cot_logvar)
    gm.graph.eliminate_dead_code()
    gm.recompile()
    return gm.eval()


def autograd_vjp(encoder: torch.nn.Module, frames: torch.Tensor, cot_mean: torch.Tensor,
                 cot_logvar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The same VJP by plain ``torch.autograd.grad``, the ground truth the graph is checked against."""
    x = frames.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        mean, logvar = encoder(x)
        (grad,) = torch.autograd.grad((mean, logvar), (x,), (cot_mean, cot_logvar))
    return mean.detach(), logvar.detach(), grad.detach()
