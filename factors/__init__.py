"""Custom GTSAM factors and the measurement models behind them (numpy, scipy, gtsam only)."""

__all__: list[str] = []
