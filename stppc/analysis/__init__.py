"""What runs mean: metrics, claims, the comparison, ablation, the tolerance gate, robustness and the benchmarks."""

__all__ = ['ablation', 'bench', 'claims', 'comparison', 'gate', 'gate_scenarios', 'metrics', 'robustness']
