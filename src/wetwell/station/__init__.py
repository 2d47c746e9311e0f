"""The virtual station: first-principles physics of a wet well with pumps on one rising main."""
