"""File names and other text from disk made printable: undecodable file-name bytes (kept by `os.listdir` as lone
surrogates) shown as `\\xNN`, for Parquet string columns, reject reasons and one-line errors alike."""


def printable(name: str) -> str:
    """A file name as valid UTF-8 text: bytes that are not UTF-8 (kept by `os.listdir` as lone surrogates) shown as
    `\\xNN` escapes, so that the name can go into a Parquet string column and a one-line error."""
    if is_utf8(name):
        return name
    try:
        return name.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:  # a surrogate that no file-name byte maps to (e.g. `\ud800` from JSON)
        return name.encode("utf-8", "backslashreplace").decode("utf-8")


def is_utf8(name: str) -> bool:
    """True when `name` can be written as UTF-8 (no lone surrogates from undecodable file-name bytes)."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


__all__ = ["is_utf8", "printable"]
