//! `dtp up --secure` and the configs of `deploy/zenoh/secure/`: who may
//! publish what is configuration, not convention. Beside the peers (they
//! load what it writes); the grants are the machines' manifests.
//!
//! Every session authenticates (zenoh `transport/auth/usrpwd`, or the
//! certificate of an mTLS link) and every peer enforces an access-control
//! list (`access_control`, `default_permission: "deny"`) that lets each key
//! be put only by its owner ([`User::puts`]), each queryable be declared and
//! answered only by its owner, and each query be sent only by the user that
//! needs it. The `observer` user may subscribe to everything and declare the
//! liveliness token `ready/up` (what `dtp up`'s own session does), nothing
//! else.
//!
//! **Who dials whom.** zenoh's usrpwd authenticates the side that opens a
//! link to the side that accepts it, not the other way round, and one link
//! joins two sessions. So the links go one way, in the order of
//! [`User::PEERS`]: each peer dials the ones before it and accepts the ones
//! after it. Every *command* then arrives on a link its receiver accepted
//! and authenticated by password: horizon (planner → selector), reference
//! (selector → controller), torque (controller → sim). On a link a peer
//! dialled itself, the other side is the session at the address it was
//! configured with, identified by its zid (set per run); scouting and gossip
//! are off, so a peer dials nothing else. With mTLS ([`Auth::Tls`]) both
//! sides of every link are authenticated by certificate and the common
//! names are the subjects.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use dtp_interfaces::{Keys, PeerId, Service, Topic};
use dtp_params::machines::Role;
use serde_json::{json, Value};

/// A principal of a secure deployment: the four peers, `observer` (read
/// only) and `operator` (goals and disturbances).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum User {
    Sim,
    Controller,
    Selector,
    Planner,
    Observer,
    Operator,
}

impl User {
    /// Every user.
    pub const ALL: [User; 6] = [
        User::Sim,
        User::Controller,
        User::Selector,
        User::Planner,
        User::Observer,
        User::Operator,
    ];

    /// The peers in dial order: each dials the ones before it. The sim (the
    /// plant, or the arm's driver) dials nobody, so everything reaching it
    /// arrives on links it authenticated.
    pub const PEERS: [User; 4] = [User::Sim, User::Controller, User::Selector, User::Planner];

    /// The peer it is, if it is one.
    pub fn peer(self) -> Option<PeerId> {
        match self {
            User::Sim => Some(PeerId::Sim),
            User::Controller => Some(PeerId::Controller),
            User::Selector => Some(PeerId::Selector),
            User::Planner => Some(PeerId::Planner),
            User::Observer | User::Operator => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            User::Observer => "observer",
            User::Operator => "operator",
            p => p.peer().map_or("?", PeerId::name),
        }
    }

    pub fn from_name(name: &str) -> Option<User> {
        User::ALL.into_iter().find(|u| u.name() == name)
    }

    /// What a peer does on either clock: its machines' manifests.
    fn role(self) -> Option<&'static Role> {
        static ROLES: std::sync::OnceLock<[(PeerId, Role); 4]> = std::sync::OnceLock::new();
        let p = self.peer()?;
        ROLES
            .get_or_init(dtp_params::machines::roles)
            .iter()
            .find(|(id, _)| *id == p)
            .map(|(_, r)| r)
    }

    /// Keys this user may put (`health/<peer>`: its own): a peer's
    /// publications; the operator's disturbances.
    pub fn puts(self) -> Vec<Topic> {
        match (self.role(), self) {
            (Some(r), _) => r.publishes.clone(),
            (None, User::Operator) => vec![Topic::Disturbance],
            (None, _) => Vec::new(),
        }
    }

    /// Queryables this user declares and answers: a peer's services.
    pub fn serves(self) -> Vec<Service> {
        self.role().map_or_else(Vec::new, |r| r.serves.clone())
    }

    /// Queries this user sends: a peer's asks and polls; the operator's goals.
    pub fn asks(self) -> Vec<Service> {
        match (self.role(), self) {
            (Some(r), _) => r.asks.clone(),
            (None, User::Operator) => vec![Service::Goal],
            (None, _) => Vec::new(),
        }
    }

    /// Name of its liveliness token `ready/<name>`.
    pub fn token(self) -> Option<&'static str> {
        match self {
            User::Observer => Some("up"),
            User::Operator => None,
            p => Some(p.name()),
        }
    }

    fn rank(self) -> Option<usize> {
        User::PEERS.iter().position(|p| *p == self)
    }

    /// The peers this peer dials (empty for the sim and for non-peers,
    /// which dial whatever they are given).
    pub fn dials(self) -> Vec<User> {
        match self.rank() {
            Some(r) => User::PEERS[..r].to_vec(),
            None => Vec::new(),
        }
    }

    /// The users that open links to this peer: the peers after it, the
    /// observer, and the operator where it has business (goals at the
    /// planner, disturbances at the sim). Only they are in its password
    /// dictionary.
    pub fn accepts(self) -> Vec<User> {
        let Some(r) = self.rank() else {
            return Vec::new();
        };
        let mut v = User::PEERS[r + 1..].to_vec();
        v.push(User::Observer);
        if matches!(self, User::Planner | User::Sim) {
            v.push(User::Operator);
        }
        v
    }
}

/// How a peer tells who is on the other side of a link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ident {
    /// The username it authenticated (it accepted the link).
    Username,
    /// The zid of the peer it dialled.
    Zid(String),
    /// The common name of the certificate (mTLS, either direction).
    CertCommonName,
}

/// One entry of the rule table (flow, message, keys).
struct Grant {
    id: String,
    flows: &'static [&'static str],
    messages: &'static [&'static str],
    keys: Vec<String>,
}

fn topic_keys(keys: &Keys, u: User, topics: &[Topic]) -> Vec<String> {
    topics.iter().map(|t| t.key_of(keys, u.name())).collect()
}

fn service_keys(keys: &Keys, services: impl Iterator<Item = Service>) -> Vec<String> {
    services.map(|s| s.key(keys)).collect()
}

/// The `access_control` section of `me`'s config: one subject and one
/// policy per user that may talk to it.
pub fn access_control(keys: &Keys, me: User, remotes: &[(User, Ident)]) -> Value {
    let mut rules: BTreeMap<String, Grant> = BTreeMap::new();
    let mut add = |g: Grant| -> Option<String> {
        if g.keys.is_empty() {
            return None;
        }
        let id = g.id.clone();
        rules.entry(id.clone()).or_insert(g);
        Some(id)
    };
    // What every authenticated user may do: subscribe (to data and to
    // liveliness) and ask which tokens are alive, on any key expression (a
    // rule covers a declaration only if it includes it, so `dtp/**` needs
    // `**`). Declarations carry no data; reading is allowed to everyone
    // who authenticated.
    let common = add(Grant {
        id: "subscribe".into(),
        flows: &["ingress", "egress"],
        messages: &[
            "declare_subscriber",
            "declare_liveliness_subscriber",
            "liveliness_query",
        ],
        keys: vec!["**".into()],
    });
    // What `me` sends to anyone: its keys, its queryables, its token.
    let mine = [
        add(Grant {
            id: format!("{}-puts", me.name()),
            flows: &["egress"],
            messages: &["put"],
            keys: topic_keys(keys, me, &me.puts()),
        }),
        add(Grant {
            id: format!("{}-serves", me.name()),
            flows: &["egress"],
            messages: &["declare_queryable"],
            keys: service_keys(keys, me.serves().into_iter()),
        }),
        add(Grant {
            id: format!("{}-token", me.name()),
            flows: &["egress"],
            messages: &["liveliness_token"],
            keys: me.token().map(|t| keys.ready(t)).into_iter().collect(),
        }),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for (r, ident) in remotes {
        let name = r.name();
        let mut subject = json!({ "id": name });
        match ident {
            Ident::Username => subject["usernames"] = json!([name]),
            Ident::Zid(z) => subject["zids"] = json!([z]),
            Ident::CertCommonName => subject["cert_common_names"] = json!([name]),
        }
        subjects.push(subject);
        // Queries between the two, each way.
        let (my_asks, their_asks) = (me.asks(), r.asks());
        let asked_of_me = me.serves().into_iter().filter(|s| their_asks.contains(s));
        let asked_by_me = r.serves().into_iter().filter(|s| my_asks.contains(s));
        let asked_of_me: Vec<Service> = asked_of_me.collect();
        let asked_by_me: Vec<Service> = asked_by_me.collect();
        let theirs = [
            add(Grant {
                id: format!("{name}-puts-in"),
                flows: &["ingress"],
                messages: &["put"],
                keys: topic_keys(keys, *r, &r.puts()),
            }),
            add(Grant {
                id: format!("{name}-serves-in"),
                flows: &["ingress"],
                messages: &["declare_queryable"],
                keys: service_keys(keys, r.serves().into_iter()),
            }),
            add(Grant {
                id: format!("{name}-token-in"),
                flows: &["ingress"],
                messages: &["liveliness_token"],
                keys: r.token().map(|t| keys.ready(t)).into_iter().collect(),
            }),
            add(Grant {
                id: format!("{name}-asks-{}", me.name()),
                flows: &["ingress"],
                messages: &["query"],
                keys: service_keys(keys, asked_of_me.iter().copied()),
            }),
            add(Grant {
                id: format!("{}-answers-{name}", me.name()),
                flows: &["egress"],
                messages: &["reply"],
                keys: service_keys(keys, asked_of_me.iter().copied()),
            }),
            add(Grant {
                id: format!("{}-asks-{name}", me.name()),
                flows: &["egress"],
                messages: &["query"],
                keys: service_keys(keys, asked_by_me.iter().copied()),
            }),
            add(Grant {
                id: format!("{name}-answers-{}", me.name()),
                flows: &["ingress"],
                messages: &["reply"],
                keys: service_keys(keys, asked_by_me.iter().copied()),
            }),
        ];
        let ids: Vec<String> = std::iter::once(common.clone())
            .chain(mine.iter().cloned())
            .chain(theirs)
            .flatten()
            .collect();
        policies.push(json!({ "id": name, "subjects": [name], "rules": ids }));
    }
    let rules: Vec<Value> = rules
        .into_values()
        .map(|g| {
            json!({
                "id": g.id,
                "permission": "allow",
                "flows": g.flows,
                "messages": g.messages,
                "key_exprs": g.keys,
            })
        })
        .collect();
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// What `deploy/zenoh/secure/make-credentials.sh` replaces in a template.
pub const PASSWORD_SLOT: &str = "PASSWORD-FROM-make-credentials.sh";
/// See [`PASSWORD_SLOT`].
pub const DICTIONARY_SLOT: &str = "DICTIONARY-FROM-make-credentials.sh";

/// How sessions authenticate.
#[derive(Debug, Clone)]
pub enum Auth {
    /// usrpwd over TCP: this user's password and (peers only) its
    /// dictionary file. zenoh takes the password only inline (its
    /// `__config__` includes work for plugins only), so a template for
    /// `make-credentials.sh` has [`PASSWORD_SLOT`] and [`DICTIONARY_SLOT`]
    /// instead.
    UsrPwd {
        password: Option<String>,
        dictionary: Option<PathBuf>,
    },
    /// mTLS: the CA, this session's certificate and key (the same pair to
    /// listen and to connect; its common name is the user's name).
    Tls {
        ca: String,
        cert: String,
        key: String,
    },
}

/// A zenoh session config (JSON, valid json5) for `user`.
pub struct SessionPlan<'a> {
    pub keys: &'a Keys,
    pub user: User,
    /// zid to use (peers: the others' configs name it), if any.
    pub zid: Option<String>,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub auth: Auth,
    /// Peers only: how it identifies each user that may talk to it.
    pub remotes: Vec<(User, Ident)>,
}

impl SessionPlan<'_> {
    pub fn config(&self) -> Value {
        let mut c = json!({
            "mode": "peer",
            // Links go one way, so a restarted peer is dialled again by the
            // others: retry every second at most, not zenoh's 4 s.
            "connect": {
                "endpoints": self.connect,
                "retry": { "period_init_ms": 250, "period_max_ms": 1000 },
            },
            // A peer dials only the endpoints it is given.
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        });
        if let Some(z) = &self.zid {
            c["id"] = json!(z);
        }
        if !self.listen.is_empty() {
            c["listen"] = json!({ "endpoints": self.listen });
        }
        match &self.auth {
            Auth::UsrPwd {
                password,
                dictionary,
            } => {
                let mut u = json!({ "user": self.user.name() });
                u["password"] = json!(password.as_deref().unwrap_or(PASSWORD_SLOT));
                if User::PEERS.contains(&self.user) {
                    let d = dictionary.as_ref().map(|d| d.display().to_string());
                    u["dictionary_file"] = json!(d.as_deref().unwrap_or(DICTIONARY_SLOT));
                }
                c["transport"] = json!({ "auth": { "usrpwd": u } });
            }
            Auth::Tls { ca, cert, key } => {
                c["transport"] = json!({ "link": { "tls": {
                    "root_ca_certificate": ca,
                    "enable_mtls": true,
                    "verify_name_on_connect": true,
                    "listen_certificate": cert,
                    "listen_private_key": key,
                    "connect_certificate": cert,
                    "connect_private_key": key,
                }}});
            }
        }
        if !self.remotes.is_empty() {
            c["access_control"] = access_control(self.keys, self.user, &self.remotes);
        }
        c
    }
}

/// The remotes of peer `me` and how it identifies them: by username the
/// users it accepts, by zid (`zid_of`) the peers it dials; with mTLS, all by
/// certificate.
pub fn remotes_of(me: User, tls: bool, zid_of: impl Fn(User) -> String) -> Vec<(User, Ident)> {
    let mut v: Vec<(User, Ident)> = me
        .dials()
        .into_iter()
        .map(|u| {
            let id = if tls {
                Ident::CertCommonName
            } else {
                Ident::Zid(zid_of(u))
            };
            (u, id)
        })
        .collect();
    v.extend(me.accepts().into_iter().map(|u| {
        let id = if tls {
            Ident::CertCommonName
        } else {
            Ident::Username
        };
        (u, id)
    }));
    v
}

/// Passwords of the six users.
#[derive(Clone)]
pub struct Credentials(BTreeMap<User, String>);

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Credentials({} users, passwords hidden)", self.0.len())
    }
}

impl Credentials {
    /// Fresh random passwords (128 bits each, from the OS).
    pub fn generate() -> anyhow::Result<Self> {
        let mut m = BTreeMap::new();
        for u in User::ALL {
            m.insert(u, random_hex(16)?);
        }
        Ok(Credentials(m))
    }

    /// Reads `user:password` lines (zenoh's dictionary format) naming every
    /// user; the file must not be readable by group or others.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let what = || format!("--credentials {}", path.display());
        let meta = std::fs::metadata(path).with_context(what)?;
        if meta.permissions().mode() & 0o077 != 0 {
            bail!(
                "{}: readable by group or others (mode {:o}); chmod 600 it",
                what(),
                meta.permissions().mode() & 0o777
            );
        }
        let text = std::fs::read_to_string(path).with_context(what)?;
        let mut m = BTreeMap::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((u, p)) = line.split_once(':') else {
                bail!("{}: line {}: expected user:password", what(), n + 1);
            };
            let Some(user) = User::from_name(u.trim()) else {
                bail!("{}: line {}: unknown user {:?}", what(), n + 1, u.trim());
            };
            let p = p.trim();
            if p.is_empty() || p.contains(char::is_whitespace) {
                bail!(
                    "{}: line {}: the password of {} is empty or has spaces",
                    what(),
                    n + 1,
                    user.name()
                );
            }
            m.insert(user, p.to_string());
        }
        if let Some(u) = User::ALL.iter().find(|u| !m.contains_key(u)) {
            bail!("{}: no password for user {}", what(), u.name());
        }
        Ok(Credentials(m))
    }

    pub fn password(&self, u: User) -> &str {
        self.0.get(&u).map(String::as_str).unwrap_or_default()
    }

    /// The dictionary of peer `me`: the users it accepts.
    fn dictionary(&self, me: User) -> String {
        me.accepts()
            .into_iter()
            .map(|u| format!("{}:{}\n", u.name(), self.password(u)))
            .collect()
    }

    fn all_lines(&self) -> String {
        User::ALL
            .iter()
            .map(|u| format!("{}:{}\n", u.name(), self.password(*u)))
            .collect()
    }
}

fn random_hex(n: usize) -> anyhow::Result<String> {
    let mut b = vec![0u8; n];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .context("reading /dev/urandom")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Writes `text` to `path` with mode 0600 (via a temporary file and a
/// rename, so nobody ever reads half a file or a wider mode).
pub fn write_private(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)
        .with_context(|| tmp.display().to_string())?;
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    std::fs::rename(&tmp, path).with_context(|| path.display().to_string())?;
    Ok(())
}

/// A config as text: `// header` lines, then the JSON (valid json5),
/// pretty-printed by serde.
fn render(header: &str, v: &Value) -> String {
    let mut s: String = header.lines().map(|l| format!("// {l}\n")).collect();
    s.push_str(&serde_json::to_string_pretty(v).unwrap_or_default());
    s.push('\n');
    s
}

/// The files of one `dtp up --secure` run, all in `<out>/secure/` (mode
/// 0700; every file 0600).
#[derive(Debug, Clone)]
pub struct SecureRun {
    pub dir: PathBuf,
    /// Config of each peer, by name.
    pub peers: BTreeMap<&'static str, PathBuf>,
    /// Config for observer sessions (`dtp up`'s own, zenoh-cli): dials
    /// every peer.
    pub observer: PathBuf,
    /// Config for the operator (`dtp goal`, disturbances): dials the
    /// planner and the sim.
    pub operator: PathBuf,
    /// Endpoint of each peer.
    pub endpoints: BTreeMap<&'static str, String>,
}

impl SecureRun {
    /// Writes credentials (generated, or `given`), dictionaries and the
    /// six session configs for peers listening on `tcp/127.0.0.1:<port>`
    /// (`port_of` by peer name).
    pub fn prepare(
        out: &Path,
        keys: &Keys,
        port_of: impl Fn(&str) -> u16,
        given: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let dir = out.join("secure");
        std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))?;
        let dir = dir.canonicalize().unwrap_or(dir);
        let creds = match given {
            Some(p) => Credentials::load(p)?,
            None => {
                let c = Credentials::generate()?;
                write_private(&dir.join("passwords.txt"), &c.all_lines())?;
                c
            }
        };
        let mut zids = BTreeMap::new();
        for p in User::PEERS {
            // A zid is hex without leading zeros.
            zids.insert(p, format!("d7{}", random_hex(15)?));
        }
        let zid_of = |u: User| zids.get(&u).cloned().unwrap_or_default();
        let endpoint = |u: User| format!("tcp/127.0.0.1:{}", port_of(u.name()));
        let mut peers = BTreeMap::new();
        let mut endpoints = BTreeMap::new();
        for p in User::PEERS {
            let dict = dir.join(format!("{}.dict", p.name()));
            write_private(&dict, &creds.dictionary(p))?;
            let plan = SessionPlan {
                keys,
                user: p,
                zid: Some(zid_of(p)),
                listen: vec![endpoint(p)],
                connect: p.dials().into_iter().map(endpoint).collect(),
                auth: Auth::UsrPwd {
                    password: Some(creds.password(p).to_string()),
                    dictionary: Some(dict),
                },
                remotes: remotes_of(p, false, zid_of),
            };
            let path = dir.join(format!("{}.json5", p.name()));
            let header = format!(
                "dtp {} of this `dtp up --secure` run (secret: mode 0600)",
                p.name()
            );
            write_private(&path, &render(&header, &plan.config()))?;
            peers.insert(p.name(), path);
            endpoints.insert(p.name(), endpoint(p));
        }
        let leaf = |u: User, dials: &[User]| -> anyhow::Result<PathBuf> {
            let plan = SessionPlan {
                keys,
                user: u,
                zid: None,
                listen: Vec::new(),
                connect: dials.iter().map(|p| endpoint(*p)).collect(),
                auth: Auth::UsrPwd {
                    password: Some(creds.password(u).to_string()),
                    dictionary: None,
                },
                remotes: Vec::new(),
            };
            let path = dir.join(format!("{}.json5", u.name()));
            let header = format!(
                "zenoh session of user {} for this `dtp up --secure` run (secret: mode 0600)",
                u.name()
            );
            write_private(&path, &render(&header, &plan.config()))?;
            Ok(path)
        };
        let observer = leaf(User::Observer, &User::PEERS)?;
        let operator = leaf(User::Operator, &[User::Planner, User::Sim])?;
        Ok(SecureRun {
            dir,
            peers,
            observer,
            operator,
            endpoints,
        })
    }
}

/// Where a deployment's hosts are (by hand: `deploy/zenoh/secure/`).
pub struct Deployment {
    /// Address of each peer's host.
    pub host_of: fn(User) -> &'static str,
    pub tls: bool,
}

/// Fixed zids of the hand-written single-host deployment (the dialling
/// side of a link names the other by zid).
fn fixed_zid(u: User) -> String {
    let n = User::PEERS.iter().position(|p| *p == u).unwrap_or(0) + 1;
    format!("d7{n:030x}")
}

/// Port of each peer in `deploy/zenoh/` (as the plain configs have them).
fn fixed_port(u: User) -> u16 {
    match u {
        User::Planner => 7447,
        User::Selector => 7448,
        User::Controller => 7449,
        _ => 7450,
    }
}

/// The files of `deploy/zenoh/secure/<dir>/` for a deployment: name and text.
pub fn deploy_files(keys: &Keys, d: &Deployment) -> Vec<(String, String)> {
    let scheme = if d.tls { "tls" } else { "tcp" };
    let endpoint = |u: User| format!("{scheme}/{}:{}", (d.host_of)(u), fixed_port(u));
    let mut files = Vec::new();
    for u in User::ALL {
        let dials = match u {
            User::Observer => User::PEERS.to_vec(),
            User::Operator => vec![User::Planner, User::Sim],
            p => p.dials(),
        };
        let is_peer = User::PEERS.contains(&u);
        let auth = if d.tls {
            let c = "deploy/certs/out";
            Auth::Tls {
                ca: format!("{c}/ca.pem"),
                cert: format!("{c}/{}.pem", u.name()),
                key: format!("{c}/{}.key", u.name()),
            }
        } else {
            Auth::UsrPwd {
                password: None,
                dictionary: None,
            }
        };
        let plan = SessionPlan {
            keys,
            user: u,
            zid: (is_peer && !d.tls).then(|| fixed_zid(u)),
            listen: if is_peer {
                vec![endpoint(u)]
            } else {
                Vec::new()
            },
            connect: dials.into_iter().map(endpoint).collect(),
            auth,
            remotes: if is_peer {
                remotes_of(u, d.tls, fixed_zid)
            } else {
                Vec::new()
            },
        };
        let what = if is_peer {
            format!("dtp {}", u.name())
        } else {
            format!("a session of user {}", u.name())
        };
        let (how, run) = if d.tls {
            let acl = if is_peer {
                ", access control by certificate common name"
            } else {
                ""
            };
            (
                format!(
                    "mTLS with the certificates of deploy/certs/make-certs.sh (CN = user){acl}"
                ),
                format!("--config deploy/zenoh/secure/multi-host/{}.json5", u.name()),
            )
        } else {
            let acl = if is_peer {
                ", access control by username (links it accepts) and zid (links it dials)"
            } else {
                ""
            };
            (
                format!("a TEMPLATE: deploy/zenoh/secure/make-credentials.sh writes it with the secrets to deploy/zenoh/secure/credentials/{}.json5; usrpwd{acl}", u.name()),
                format!("--config deploy/zenoh/secure/credentials/{}.json5", u.name()),
            )
        };
        let header = format!(
            "GENERATED by `DTP_WRITE_DEPLOY=1 cargo test --release --workspace\n\
             deploy_configs_are_current` from components/peer/src/secure.rs; do not\n\
             edit by hand.\n\
             {what}: {how}.\n  {run}"
        );
        files.push((
            format!("{}.json5", u.name()),
            render(&header, &plan.config()),
        ));
    }
    files
}

/// The hand-written deployments: directory under `deploy/zenoh/secure/`.
pub fn deployments() -> [(&'static str, Deployment); 2] {
    [
        (
            "single-host",
            Deployment {
                host_of: |_| "127.0.0.1",
                tls: false,
            },
        ),
        (
            "multi-host",
            Deployment {
                host_of: |u| {
                    if u == User::Planner {
                        "10.0.0.1"
                    } else {
                        "10.0.0.2"
                    }
                },
                tls: true,
            },
        ),
    ]
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn links_go_one_way_and_cover_every_pair() {
        for (i, a) in User::PEERS.iter().enumerate() {
            for b in &User::PEERS[i + 1..] {
                assert!(b.dials().contains(a) && !a.dials().contains(b));
                assert!(a.accepts().contains(b) && !b.accepts().contains(a));
            }
        }
        assert!(User::Sim.dials().is_empty());
    }

    /// What the one-way links rest on: the sim serves and asks nothing (all
    /// it hears arrives on links it accepted), the observer puts nothing,
    /// the operator only disturbances and goals.
    #[test]
    fn the_sim_only_listens_and_the_observer_only_reads() {
        assert!(User::Sim.asks().is_empty() && User::Sim.serves().is_empty());
        assert!(User::Observer.puts().is_empty() && User::Observer.asks().is_empty());
        assert_eq!(User::Operator.puts(), [Topic::Disturbance]);
        assert_eq!(User::Operator.asks(), [Service::Goal]);
    }

    #[test]
    fn only_the_owner_may_put_a_key() {
        let keys = Keys::default();
        let acl = access_control(
            &keys,
            User::Sim,
            &remotes_of(User::Sim, false, |_| String::new()),
        );
        let rules = acl["rules"].as_array().unwrap();
        let torque = keys.torque();
        let granted: Vec<&str> = rules
            .iter()
            .filter(|r| r["messages"] == json!(["put"]) && r["flows"] == json!(["ingress"]))
            .filter(|r| r["key_exprs"].as_array().unwrap().contains(&json!(torque)))
            .map(|r| r["id"].as_str().unwrap())
            .collect();
        assert_eq!(granted, ["controller-puts-in"]);
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == "observer")
            .unwrap();
        for id in policy["rules"].as_array().unwrap() {
            let r = rules.iter().find(|r| &r["id"] == id).unwrap();
            let ingress = r["flows"].as_array().unwrap().contains(&json!("ingress"));
            let msgs = r["messages"].as_array().unwrap();
            if ingress {
                assert!(!msgs.contains(&json!("put")) && !msgs.contains(&json!("query")));
            }
        }
    }

    #[test]
    fn credentials_files_must_be_private_and_complete() {
        let dir = std::env::temp_dir().join(format!("dtp-creds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("c.txt");
        let c = Credentials::generate().unwrap();
        write_private(&f, &c.all_lines()).unwrap();
        assert_eq!(
            std::fs::metadata(&f).unwrap().permissions().mode() & 0o777,
            0o600
        );
        let back = Credentials::load(&f).unwrap();
        assert_eq!(back.password(User::Sim), c.password(User::Sim));
        assert_eq!(c.password(User::Sim).len(), 32);
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(Credentials::load(&f).is_err());
        write_private(&f, "sim:x\n").unwrap();
        let e = Credentials::load(&f).unwrap_err().to_string();
        assert!(e.contains("no password for user"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// `deploy/zenoh/secure/` is what this module generates
    /// (`DTP_WRITE_DEPLOY=1` rewrites it).
    #[test]
    fn deploy_configs_are_current() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/zenoh/secure");
        let write = std::env::var_os("DTP_WRITE_DEPLOY").is_some();
        let keys = Keys::default();
        for (dir, d) in deployments() {
            for (name, text) in deploy_files(&keys, &d) {
                let path = root.join(dir).join(&name);
                if write {
                    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
                    std::fs::write(&path, &text).unwrap();
                }
                let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
                assert!(
                    on_disk == text,
                    "{} is stale: DTP_WRITE_DEPLOY=1 cargo test --release --workspace deploy_configs_are_current",
                    path.display()
                );
            }
        }
    }
}
