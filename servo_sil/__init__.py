"""The servo SIL tool: command line, process orchestration, bags, plots and inspection."""
