"""Evaluation by the paper's protocol (supplement, section 1), the quality benchmark and HTML reports.

- `secad.eval.metrics.evaluate(pred, gt, program=None, *, seed=0)`: CD, ECD, NC, #P, IoU, validity.
- `secad.eval.report.write_report(out_dir)`: a self-contained report.html for a reconstruct folder.
- `secad.eval.quality.run_quality_benchmark(...)`: `secad bench quality`.
"""
