"""The offline tools: recorded and offline runs loaded, plotted and tabulated."""
