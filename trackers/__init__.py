"""py-pde tracker plugins and the image analyses they run frame by frame."""

__all__: list[str] = []
