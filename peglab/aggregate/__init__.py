"""From cell files to figures, the CSVs behind them and reports. Reads files only: never imports torch."""
