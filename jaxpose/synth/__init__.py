"""Synthetic recording sessions with ground truth: rig, walking animal, renderers, writer.

Entry point: :func:`jaxpose.synth.writer.write_synthetic_session`.
"""
