//! The web side: pages, the screens' WebSockets, and the console's API. Every handler is
//! async and holds the shared lock only to copy out what it sends; the database is read on
//! the blocking pool.

use crate::access::{Access, COOKIE, Refusal};
use crate::bridge::Shared;
use crate::console::{self, ConsoleError};
use crate::static_asset;
use crate::view::{Cursor, Screen, message};
use ar3n_msg::{Command, OperatorCommand, SessionPhase, Text};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{Html, IntoResponse, Redirect, Response};
use axum::routing::{get, post};
use axum::{Form, Json, Router};
use serde_json::{Value, json};
use std::sync::Arc;
use std::sync::mpsc::Sender;
use std::time::Duration;

/// What every handler shares.
pub struct App {
    pub shared: Arc<Shared>,
    pub commands: std::sync::Mutex<Sender<OperatorCommand>>,
    pub access: Access,
    pub console: console::Console,
    /// Sessions whose policy the keeper follows (`session_policy`).
    pub plans: std::sync::Mutex<Sender<crate::session_policy::SessionPolicy>>,
    /// Shutdown: the screens' streams end, so the server can.
    pub signals: ar3n_rt::Signals,
    /// The start in flight, if any: one at a time (`StartGate`).
    pub starting: std::sync::Mutex<StartGate>,
}

/// Starts one at a time: from the request's check to the task showing the new session, a
/// second start is refused (two operators pressing start at once get one session and one
/// clear refusal; a course's refit can take many seconds in between).
#[derive(Debug, Default)]
pub enum StartGate {
    #[default]
    Open,
    /// Being prepared (the refit, the session file).
    Preparing,
    /// Sent to the task, which showed session `before` then: closed until it shows another,
    /// or for `START_SETTLE` at most (a start the task refused).
    Sent { at: std::time::Instant, before: u64 },
}

/// How long a sent start keeps the gate closed without the task showing its session.
const START_SETTLE: std::time::Duration = std::time::Duration::from_secs(10);

/// Closes the gate for this start, or says why not; `Gate::release` opens it on failure.
fn take_start(app: &App) -> Result<u64, ApiError> {
    let session = app.shared.live().task.map_or(0, |t| t.session_id);
    let mut g = app.starting.lock().unwrap_or_else(|e| e.into_inner());
    let busy = match *g {
        StartGate::Open => false,
        StartGate::Preparing => true,
        StartGate::Sent { at, before } => before == session && at.elapsed() < START_SETTLE,
    };
    if busy {
        return Err(ConsoleError::Refused(
            "another session is being started: wait for it to begin".into(),
        )
        .into());
    }
    *g = StartGate::Preparing;
    Ok(session)
}

/// The gate after this start: sent (closed until the task shows it) or open again.
fn settle_start(app: &App, sent_over: Option<u64>) {
    *app.starting.lock().unwrap_or_else(|e| e.into_inner()) = match sent_over {
        Some(before) => StartGate::Sent {
            at: std::time::Instant::now(),
            before,
        },
        None => StartGate::Open,
    };
}

/// Runs a start through the gate: checked, prepared by `prepare` (blocking), sent.
async fn gated_start(
    app: &Arc<App>,
    prepare: impl FnOnce(console::Console) -> Result<console::Prepared, ConsoleError> + Send + 'static,
) -> Result<Json<Value>, ApiError> {
    ready_to_start(app)?;
    let before = take_start(app)?;
    let c = app.console.clone();
    let r = match tokio::task::spawn_blocking(move || prepare(c)).await {
        Ok(Ok(p)) => start_prepared(app, p),
        Ok(Err(e)) => Err(e.into()),
        Err(e) => Err(internal(e)),
    };
    settle_start(app, r.is_ok().then_some(before));
    r
}

type AppState = State<Arc<App>>;

/// A refusal or a failure, as JSON `{"error": …}` with its status.
pub struct ApiError(pub StatusCode, pub String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(json!({"error": self.1}))).into_response()
    }
}

/// Each kind its status: 400 a bad request, 404 what it names is missing, 409 refused now,
/// 500 a failure whose detail goes to the log, not to the browser.
impl From<console::ConsoleError> for ApiError {
    fn from(e: console::ConsoleError) -> Self {
        use console::ConsoleError as E;
        match e {
            E::BadRequest(m) => ApiError(StatusCode::BAD_REQUEST, m),
            E::NotFound(m) => ApiError(StatusCode::NOT_FOUND, m),
            E::Refused(m) => ApiError(StatusCode::CONFLICT, m),
            E::Unavailable(m) => ApiError(StatusCode::SERVICE_UNAVAILABLE, m),
            E::Internal(e) => internal(e),
        }
    }
}

/// An internal failure: logged with its detail, answered without it.
fn internal(e: impl std::fmt::Display) -> ApiError {
    tracing::error!("console request failed: {e:#}");
    ApiError(
        StatusCode::INTERNAL_SERVER_ERROR,
        "internal error: the web daemon's log (journalctl -u ar3n-web) has the detail".into(),
    )
}

pub fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(|| async { Redirect::to("/console") }))
        .route(
            "/patient",
            get(|| async { Html(static_asset("patient.html").1) }),
        )
        .route(
            "/console",
            get(|| async { Html(static_asset("console.html").1) }),
        )
        .route("/login", get(login_page).post(login))
        .route("/assets/{name}", get(asset))
        .route("/ws/patient", get(ws_patient))
        .route("/ws/console", get(ws_console))
        .route("/api/studies", get(studies))
        .route("/api/patients", get(patients))
        .route("/api/patients/{code}/start", post(start_course))
        .route("/patients/{code}", get(patient_page))
        .route("/api/policies", get(policies))
        .route("/api/start", post(start))
        .route("/api/command/{name}", post(command))
        .route("/api/policy", post(activate))
        .layer(axum::middleware::from_fn_with_state(app.clone(), guard))
        .with_state(app)
}

/// The access rules before any handler: the token (except for the login page and its
/// assets), and the origin of state changes and WebSockets.
async fn guard(State(app): AppState, req: Request, next: Next) -> Response {
    let path = req.uri().path();
    let open = path == "/login" || path.starts_with("/assets/");
    let websocket = path.starts_with("/ws/");
    let checked = match open {
        true => Ok(()),
        false => app.access.authorised(req.headers()),
    }
    .and_then(|()| Access::same_origin(req.method(), websocket, req.headers()));
    match checked {
        Ok(()) => next.run(req).await,
        Err(Refusal::Token)
            if req.method() == Method::GET && !path.starts_with("/api/") && !websocket =>
        {
            Redirect::to("/login").into_response()
        }
        Err(r) => ApiError(r.status(), r.message().into()).into_response(),
    }
}

async fn asset(Path(name): Path<String>) -> Response {
    let (kind, body) = static_asset(&name);
    if body.is_empty() {
        return (StatusCode::NOT_FOUND, "no such asset").into_response();
    }
    (
        [
            (header::CONTENT_TYPE, kind),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

async fn login_page(State(app): AppState) -> Response {
    if !app.access.token_required() {
        return Redirect::to("/console").into_response();
    }
    Html(static_asset("login.html").1).into_response()
}

#[derive(serde::Deserialize)]
struct LoginForm {
    token: String,
}

async fn login(State(app): AppState, Form(f): Form<LoginForm>) -> Response {
    if !app.access.is_token(&f.token) {
        tracing::warn!("console: a sign-in with a wrong token was refused");
        return (StatusCode::UNAUTHORIZED, Html(static_asset("login.html").1)).into_response();
    }
    let cookie = format!("{COOKIE}={}; HttpOnly; SameSite=Strict; Path=/", f.token);
    ([(header::SET_COOKIE, cookie)], Redirect::to("/console")).into_response()
}

async fn ws_patient(State(app): AppState, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |s| stream(app, s, Screen::Patient))
}

async fn ws_console(State(app): AppState, ws: WebSocketUpgrade) -> Response {
    ws.on_upgrade(move |s| stream(app, s, Screen::Console))
}

/// Frames to one screen: at most one message every 16 ms (60 Hz) with what is new. A send
/// that takes over 2 s drops the client; a slow one skips samples, it never queues them.
async fn stream(app: Arc<App>, mut socket: WebSocket, screen: Screen) {
    /// Counts the screen while it is connected (the bridge drains faster then).
    struct Connected(Arc<App>);
    impl Drop for Connected {
        fn drop(&mut self) {
            self.0
                .shared
                .screens
                .fetch_sub(1, std::sync::atomic::Ordering::Relaxed);
        }
    }
    app.shared
        .screens
        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let _connected = Connected(app.clone());
    let mut changed = app.shared.changed.subscribe();
    let mut cur = Cursor::default();
    let mut tick = tokio::time::interval(Duration::from_millis(16));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            r = changed.changed() => if r.is_err() { return },
            m = socket.recv() => match m {
                Some(Ok(_)) => continue,
                _ => return,
            },
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
        if app.signals.stop_requested() {
            let _ = socket.send(Message::Close(None)).await;
            return;
        }
        tick.tick().await;
        let text = {
            let live = app.shared.live();
            message(&live, screen, &mut cur)
        };
        let Some(text) = text else { continue };
        let sent = tokio::time::timeout(
            Duration::from_secs(2),
            socket.send(Message::Text(text.into())),
        );
        if !matches!(sent.await, Ok(Ok(()))) {
            return;
        }
    }
}

async fn studies(State(app): AppState) -> Result<Json<Value>, ApiError> {
    let c = app.console.clone();
    let v = tokio::task::spawn_blocking(move || c.studies())
        .await
        .map_err(internal)??;
    Ok(Json(v))
}

async fn patients(State(app): AppState) -> Result<Json<Value>, ApiError> {
    let c = app.console.clone();
    let v = tokio::task::spawn_blocking(move || c.patients())
        .await
        .map_err(internal)??;
    Ok(Json(v))
}

async fn patient_page(
    State(app): AppState,
    Path(code): Path<String>,
) -> Result<Html<String>, ApiError> {
    let c = app.console.clone();
    let page = tokio::task::spawn_blocking(move || c.patient_page(&code))
        .await
        .map_err(internal)??;
    Ok(Html(page))
}

/// Today's session of a patient's course, started on the task as a study subject's is.
async fn start_course(
    State(app): AppState,
    Path(code): Path<String>,
) -> Result<Json<Value>, ApiError> {
    gated_start(&app, move |c| c.prepare_course(&code)).await
}

async fn policies(State(app): AppState) -> Result<Json<Value>, ApiError> {
    Ok(Json(app.console.policies()?))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct StartRequest {
    study: String,
    subject: String,
}

fn send(app: &App, c: OperatorCommand) -> Result<(), ApiError> {
    app.commands
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .send(c)
        .map_err(|_| {
            ConsoleError::Unavailable("the bridge to the system has stopped".into()).into()
        })
}

async fn start(State(app): AppState, Json(r): Json<StartRequest>) -> Result<Json<Value>, ApiError> {
    gated_start(&app, move |c| c.prepare(&r.study, &r.subject)).await
}

/// A session can be started from the console: a task runs, operated, and idle.
fn ready_to_start(app: &App) -> Result<(), ApiError> {
    let task = app.shared.live().task;
    let Some(task) = task else {
        return Err(ConsoleError::Refused(
            "no task daemon is running on this instance (`ar3n status`)".into(),
        )
        .into());
    };
    if task.operated == 0 {
        return Err(ConsoleError::Refused(
            "the task is running a session file; start the system with `ar3n up --console` \
             to run sessions from here"
                .into(),
        )
        .into());
    }
    if !matches!(task.phase(), Some(SessionPhase::Idle | SessionPhase::Done)) {
        return Err(ConsoleError::Refused("a session is running: stop it first".into()).into());
    }
    Ok(())
}

fn start_prepared(app: &App, mut p: console::Prepared) -> Result<Json<Value>, ApiError> {
    // The keeper follows the session from before it starts.
    if let Some(sp) = p.policy.take() {
        app.plans
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .send(sp)
            .map_err(|_| {
                ConsoleError::Unavailable("the session-policy thread has stopped".into())
            })?;
    }
    let mut cmd = OperatorCommand::new(Command::Start);
    cmd.session = Text::new(&p.file.display().to_string());
    cmd.start_at = p.first as u32;
    cmd.subject = p.subject as u64;
    cmd.origin = Text::new(&p.origin);
    send(app, cmd)?;
    Ok(Json(json!({"ok": true, "message": p.message})))
}

async fn command(State(app): AppState, Path(name): Path<String>) -> Result<Json<Value>, ApiError> {
    let c = [
        Command::Pause,
        Command::Resume,
        Command::Skip,
        Command::Stop,
    ]
    .into_iter()
    .find(|c| c.name() == name)
    .ok_or_else(|| {
        ApiError::from(ConsoleError::NotFound(format!(
            "no command `{name}`: pause, resume, skip or stop"
        )))
    })?;
    // The stop's clock starts here, as the request arrives.
    send(&app, OperatorCommand::new(c))?;
    Ok(Json(json!({"ok": true, "command": c.name()})))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ActivateRequest {
    file: String,
}

async fn activate(
    State(app): AppState,
    Json(r): Json<ActivateRequest>,
) -> Result<Json<Value>, ApiError> {
    let c = app.console.clone();
    let message = tokio::task::spawn_blocking(move || c.activate(&r.file))
        .await
        .map_err(internal)??;
    Ok(Json(json!({"ok": true, "message": message})))
}
