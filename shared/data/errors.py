"""The one error a broken dataroot raises: it always names the file at fault."""


class DatasetError(Exception):
    """A dataroot is missing a file, has broken JSON or inconsistent tables."""
