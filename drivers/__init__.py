"""drivers: device interfaces and the real drivers behind them."""
