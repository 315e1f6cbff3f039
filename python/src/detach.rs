//! Long calls without the GIL: progress callbacks and Ctrl-C (`KeyboardInterrupt`) at their ticks.

use pyo3::prelude::*;
use std::any::Any;
use std::panic::AssertUnwindSafe;

/// The payload a progress tick unwinds with when the callback raised or a signal
/// (Ctrl-C) arrived: the library call is left by unwinding (its temporary outputs are
/// removed on the way), and the exception raised.
pub(crate) struct Interrupt(pub(crate) PyErr);

/// Progress ticks of a long call: each takes the GIL, checks for signals and calls the
/// user's `progress(done, total)`, if any.
pub(crate) struct Ticks {
    pub(crate) callback: Option<Py<PyAny>>,
}

impl Ticks {
    pub(crate) fn tick(&self, done: usize, total: usize) {
        let r = Python::attach(|py| -> PyResult<()> {
            py.check_signals()?;
            if let Some(cb) = &self.callback {
                cb.call1(py, (done, total))?;
            }
            Ok(())
        });
        if let Err(e) = r {
            // No panic hook runs for resume_unwind: nothing is printed.
            std::panic::resume_unwind(Box::new(Interrupt(e)));
        }
    }
}

/// Runs `f` without the GIL; an exception of a progress tick comes back as that
/// exception, any other panic goes on as one (pyo3 raises `PanicException`).
pub(crate) fn detached<T, F>(py: Python<'_>, progress: Option<Py<PyAny>>, f: F) -> PyResult<T>
where
    T: Send,
    F: Send + FnOnce(&Ticks) -> T,
{
    let ticks = Ticks { callback: progress };
    let r: Result<T, Box<dyn Any + Send>> =
        py.detach(|| std::panic::catch_unwind(AssertUnwindSafe(|| f(&ticks))));
    match r {
        Ok(v) => Ok(v),
        Err(payload) => match payload.downcast::<Interrupt>() {
            Ok(i) => Err(i.0),
            Err(other) => std::panic::resume_unwind(other),
        },
    }
}
