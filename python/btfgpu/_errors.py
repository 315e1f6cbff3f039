"""The exceptions of btfgpu (pure Python, so that FileError is both an OSError and a
btfgpu.Error)."""


class Error(Exception):
    """A btfgpu error that is neither a bad argument (ValueError) nor a file (FileError):
    the message is the one the command line prints."""


class FileError(OSError, Error):
    """A file could not be read or written: an OSError whose ``filename`` is the path and
    whose message is the one the command line prints (path and cause)."""

    def __init__(self, message, filename=None, errno=None):
        super().__init__(message)
        self.filename = filename
        self.errno = errno

    def __str__(self):
        return str(self.args[0]) if self.args else ""

    def __reduce__(self):
        return (type(self), (str(self), self.filename, self.errno))
