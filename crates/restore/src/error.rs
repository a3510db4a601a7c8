//! The crate's error type: invalid views, mounts and images.

/// Invalid view, mount or image parameters. Every variant names the view (when there is one) and
/// the config field, with the value and the allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A view parameter out of its range: `views[2].hfov_deg = 180 (view "crop"): must be …` from a
    /// list of views, `view "crop": hfov_deg = 180: must be …` from one view alone.
    #[error("{}{field} = {value}{}: must be {allowed}", view_key(*.index, .view), view_named(*.index, .view))]
    BadViewField {
        /// The view's `name`.
        view: String,
        /// Its place in the list of views, when it came from one.
        index: Option<usize>,
        /// The config key, e.g. `hfov_deg`.
        field: &'static str,
        /// The rejected value, as written.
        value: String,
        /// The allowed range in words.
        allowed: String,
    },
    /// Two views share a name.
    #[error("views[{index}].name = {name:?}: {name:?} is used twice; view names must be unique")]
    DuplicateView {
        /// The repeated name.
        name: String,
        /// The second view's place in the list.
        index: usize,
    },
    /// No view of that name is configured.
    #[error("no view named {name:?} (configured: {known})")]
    UnknownView {
        /// The requested name.
        name: String,
        /// The configured names, comma-separated.
        known: String,
    },
    /// A mount parameter out of its range.
    #[error("mount.{field} = {value}: must be {allowed}")]
    BadMount {
        /// The config key under `[mount]`.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// The allowed range in words.
        allowed: String,
    },
    /// An image buffer that does not match its declared size or format.
    #[error("image: {what}")]
    BadImage {
        /// What is wrong, with the numbers.
        what: String,
    },
    /// A map used with a source of another size.
    #[error("map built for a {map_w}x{map_h} source, given a {src_w}x{src_h} image")]
    SourceSize {
        /// Source width the map was built for.
        map_w: u32,
        /// Source height the map was built for.
        map_h: u32,
        /// Width of the image given.
        src_w: u32,
        /// Height of the image given.
        src_h: u32,
    },
    /// Invalid optics in the config.
    #[error(transparent)]
    Optics(#[from] mirrorview_optics::Error),
}

/// Where a bad view field is: `views[K].` in a list, `view "NAME": ` alone.
fn view_key(index: Option<usize>, view: &str) -> String {
    match index {
        Some(k) => format!("views[{k}]."),
        None => format!("view {view:?}: "),
    }
}

/// The view's name after the value when the key is its place in a list.
fn view_named(index: Option<usize>, view: &str) -> String {
    match index {
        Some(_) => format!(" (view {view:?})"),
        None => String::new(),
    }
}

/// Shorthand for results of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
