// A third-party OPC UA client (node-opcua) against the gateway's northbound server, for
// tests/test_north_opcua_node.py. One JSON object per line on stdout (after MARK), each
// with a "step":
// the Python test drives the soft-PLC between the steps and checks what this client saw.
//
//   node client.mjs <config.json>
//
// config: endpoint, crane, namespace (ours), clientCertificate / clientKey (PEM, the
// trusted client pair), serverCertificate (DER, pinned: trusted, nothing else is), pki (a
// folder for node-opcua's certificate store), applicationUri, operator / viewer
// ({user, token}), timeoutMs (each wait).
//
// Steps: browsed, read, subscribed, change (each data change), stop (once the crane
// moves), alarm (the fault's event), acknowledged, viewer-stop, anonymous, done; on any
// failure: error, and exit code 1.

import fs from "node:fs";
import {
  AttributeIds,
  ClientMonitoredItem,
  ClientSubscription,
  DataType,
  MessageSecurityMode,
  OPCUACertificateManager,
  OPCUAClient,
  SecurityPolicy,
  TimestampsToReturn,
  UserTokenType,
  constructEventFilter,
  makeBrowsePath,
} from "node-opcua";

const config = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));
// node-opcua logs its own warnings on stdout: ours are the lines that start with MARK
const MARK = "north-test ";
const say = (step, fields = {}) =>
  process.stdout.write(MARK + JSON.stringify({ step, ...fields }) + "\n");

function waitFor(what, predicate) {
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error(`timed out waiting for ${what}`)), config.timeoutMs);
    const poll = setInterval(() => {
      const found = predicate();
      if (found) {
        clearTimeout(timer);
        clearInterval(poll);
        resolve(found);
      }
    }, 20);
  });
}

async function certificateManager() {
  const manager = new OPCUACertificateManager({
    rootFolder: config.pki,
    automaticallyAcceptUnknownCertificate: false,
  });
  await new Promise((resolve, reject) => manager.initialize((err) => (err ? reject(err) : resolve())));
  await manager.trustCertificate(fs.readFileSync(config.serverCertificate));
  return manager;
}

function newClient(manager) {
  return OPCUAClient.create({
    applicationName: "crane-gateway node-opcua test client",
    applicationUri: config.applicationUri,
    securityMode: MessageSecurityMode.SignAndEncrypt,
    securityPolicy: SecurityPolicy.Basic256Sha256,
    certificateFile: config.clientCertificate,
    privateKeyFile: config.clientKey,
    clientCertificateManager: manager,
    endpointMustExist: true,
    connectionStrategy: { maxRetry: 0, initialDelay: 100, maxDelay: 200 },
  });
}

async function callStatus(session, objectId, methodId, inputArguments = []) {
  const result = await session.call({ objectId, methodId, inputArguments });
  return result.statusCode.name;
}

async function main() {
  const manager = await certificateManager();
  const client = newClient(manager);
  await client.connect(config.endpoint);
  const session = await client.createSession({
    type: UserTokenType.UserName,
    userName: config.operator.user,
    password: config.operator.token,
  });
  const namespaces = await session.readNamespaceArray();
  const ns = namespaces.indexOf(config.namespace);
  const id = (path) => `ns=${ns};s=Cranes/${config.crane}/${path}`;

  // browse: from the root, by browse names, as a client that knows nothing of our ids
  const found = await session.translateBrowsePath(
    makeBrowsePath("RootFolder", `/Objects/${ns}:Cranes/${ns}:${config.crane}`),
  );
  const crane = found.targets[0].targetId.toString();
  // each child as "<namespace URI>|<name>": which names are the specifications', which ours
  const children = (await session.browse(crane)).references.map(
    (r) => `${namespaces[r.browseName.namespaceIndex]}|${r.browseName.name}`,
  );
  const axesId = (await session.browse(id("Axes"))).references
    .filter((r) => r.isForward)
    .map((r) => r.browseName.name);
  say("browsed", { crane, children, axes: axesId });

  const [state, rope] = await session.read([
    { nodeId: id("State"), attributeId: AttributeIds.Value },
    { nodeId: id("RopeLength"), attributeId: AttributeIds.Value },
  ]);
  say("read", {
    state: state.value.value,
    rope: rope.value.value,
    status: [state.statusCode.name, rope.statusCode.name],
  });

  const subscription = ClientSubscription.create(session, {
    requestedPublishingInterval: 50,
    requestedLifetimeCount: 600,
    requestedMaxKeepAliveCount: 20,
    maxNotificationsPerPublish: 1000,
    publishingEnabled: true,
    priority: 10,
  });
  const latest = {};
  for (const path of ["State", "RopeLength", "Axes/trolley/SetpointSpeed"]) {
    const item = ClientMonitoredItem.create(
      subscription,
      { nodeId: id(path), attributeId: AttributeIds.Value },
      { samplingInterval: 50, discardOldest: true, queueSize: 100 },
      TimestampsToReturn.Both,
    );
    item.on("changed", (dataValue) => {
      latest[path] = dataValue.value.value;
      say("change", { path, value: dataValue.value.value });
    });
  }
  const fields = [
    "EventId", "EventType", "SourceName", "Message", "Severity", "ConditionName", "Retain",
    "ActiveState.Id", "AckedState.Id", "ConditionId",
  ];
  const events = [];
  const alarms = ClientMonitoredItem.create(
    subscription,
    { nodeId: "i=2253", attributeId: AttributeIds.EventNotifier },
    { queueSize: 100, discardOldest: true, filter: constructEventFilter(fields) },
    TimestampsToReturn.Neither,
  );
  alarms.on("changed", (values) => {
    const event = Object.fromEntries(fields.map((name, i) => [name, values[i].value]));
    events.push(event);
  });
  await waitFor("the initial values", () => latest.State !== undefined && latest.RopeLength !== undefined);
  say("subscribed");

  // the test presses forward: Stop once the crane moves
  await waitFor("the crane moving", () => ["ACCELERATING", "CRUISING"].includes(latest.State));
  say("stop", { status: await callStatus(session, crane, id("Stop")) });
  await waitFor("the stop", () => ["STOPPING", "IDLE", "FAULT"].includes(latest.State));

  // the test opens the e-stop: the fault arrives as an alarm
  const alarm = await waitFor("the fault's alarm", () =>
    events.find((e) => e.SourceName === config.crane && e["ActiveState.Id"] === true),
  );
  say("alarm", {
    message: alarm.Message.text,
    severity: alarm.Severity,
    acked: alarm["AckedState.Id"],
    retain: alarm.Retain,
    condition: alarm.ConditionId.toString(),
  });
  const ackStatus = await callStatus(session, alarm.ConditionId, "i=9111", [
    { dataType: DataType.ByteString, value: alarm.EventId },
    { dataType: DataType.LocalizedText, value: { text: "seen by node-opcua" } },
  ]);
  const acked = await waitFor("the acknowledged event", () => events.find((e) => e["AckedState.Id"] === true));
  say("acknowledged", { status: ackStatus, active: acked["ActiveState.Id"] });
  await subscription.terminate();
  await session.close();
  await client.disconnect();

  const viewerClient = newClient(manager);
  await viewerClient.connect(config.endpoint);
  const viewer = await viewerClient.createSession({
    type: UserTokenType.UserName,
    userName: config.viewer.user,
    password: config.viewer.token,
  });
  say("viewer-stop", { status: await callStatus(viewer, crane, id("Stop")) });
  await viewer.close();
  await viewerClient.disconnect();

  const anonymousClient = newClient(manager);
  await anonymousClient.connect(config.endpoint);
  try {
    const anonymous = await anonymousClient.createSession();
    say("anonymous", { session: true, status: await callStatus(anonymous, crane, id("Stop")) });
    await anonymous.close();
  } catch (err) {
    say("anonymous", { session: false, error: String(err.message).split("\n")[0] });
  }
  await anonymousClient.disconnect();
  say("done");
}

main().then(
  () => process.exit(0),
  (err) => {
    say("error", { error: String(err && err.stack ? err.stack : err) });
    process.exit(1);
  },
);
