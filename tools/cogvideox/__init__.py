"""Helpers of tools/export_cogvideox.py: CogVideoX-2B components as fixed-shape ONNX graphs.

Modules, in pipeline order:

- ``components``: the diffusers models (tiny random-weight configs or a CogVideoX-2B folder)
  and the thin wrappers whose forward is exactly what each ONNX graph computes.
- ``vjp``: the exact vector-Jacobian product of the VAE encoder, traced with ``make_fx`` into a
  plain forward graph (three decompositions for ops the ONNX translator lacks).
- ``onnx_io``: dynamo export at opset 18, the post-passes (large constant initialisers back to
  ``ConstantOfShape``; doc strings, metadata and value_info stripped), checking, onnxruntime.
- ``text``: the text embeddings (seeded stand-ins for the tiny model, T5 for a real folder).
- ``schedule``: the scheduler configuration and its ``alphas_cumprod``.
- ``reference``: closed-form inputs and the Video-SDS / image-space / NFSD reference algebra.
"""
