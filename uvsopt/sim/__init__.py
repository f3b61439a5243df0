"""The simulator: generates readings (q, s) and judges results. Data only.

Nothing under memory, estimation, constraints, control, planning or trifocal may import this
package (docs/method.md section 0); an import-linter contract enforces it.
"""
